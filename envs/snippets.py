"""Training data drawn through ``VOSequenceEnv``: N-frame snippets and long sequences.

Every item is one episode of the env (``reset(options={"start": s, "length": L})`` then its
``L`` steps, the last of which answers the last frame and returns it again), so training sees
exactly the frames, intrinsics and poses that streaming inference and evaluation see. Items are
dicts of tensors:

- ``"frames"``: ``[L, 3, H, W]`` float32 in [0, 1], what the losses compare (not colour-jittered);
- ``"frames_aug"``: ``[L, 3, H, W]`` the network inputs (colour-jittered when augmenting, else
  equal to ``"frames"``);
- ``"K"``: ``[3, 3]`` float32 intrinsics in pixels of these frames;
- ``"poses"``: ``[L, 4, 4]`` float32 true camera-to-world poses relative to the first frame (NaN
  without ground truth), ``"has_pose"``: bool;
- ``"source"``, ``"start"``: which source and frame the item comes from; ``"flipped"``: bool.

Augmentation (Monodepth2's, each with probability 1/2, one draw for the whole snippet): a colour
jitter of the network inputs (brightness, contrast, saturation factors in [0.8, 1.2], hue shift
in [-0.1, 0.1] of a turn, applied in a random order as torchvision's ``ColorJitter`` does), and a
horizontal flip of all frames, with K and the poses mirrored to match.

Randomness: an item asked for as ``dataset[(index, seed)]`` draws its augmentation from a generator
of its own seeded with ``seed``, and :class:`SeededSampler` (which the data module's training
loader uses) yields such pairs with the seed derived from (run seed, epoch, index), after a
shuffle seeded from (run seed, epoch). So the data of a step depends on nothing but the run's seed
and the step, and a run resumed from a checkpoint sees the batches an uninterrupted one sees,
whatever the number of workers. ``dataset[index]`` (a plain index) draws from torch's global
generator instead.
"""

from __future__ import annotations

import hashlib
import math
import os
from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np
import pytorch_lightning as pl
import torch
from kornia.enhance import adjust_hue
from torch.utils.data import DataLoader, Dataset, DistributedSampler

from envs.sources.base import Source
from envs.vo_sequence import VOSequenceEnv

__all__ = [
    "LongSequenceDataset",
    "SeededSampler",
    "SnippetDataModule",
    "SnippetDataset",
    "color_jitter",
    "derived_seed",
    "flip_snippet",
]

_MIRROR = torch.diag(torch.tensor([-1.0, 1.0, 1.0, 1.0]))


def _grey(frames: torch.Tensor) -> torch.Tensor:
    """ITU-R 601 luma ``[..., 1, H, W]`` of RGB ``[..., 3, H, W]`` (torchvision's weights)."""
    r, g, b = frames.unbind(-3)
    return (0.299 * r + 0.587 * g + 0.114 * b).unsqueeze(-3)


def color_jitter(
    frames: torch.Tensor,
    brightness: float,
    contrast: float,
    saturation: float,
    hue: float,
    order: Sequence[int] = (0, 1, 2, 3),
) -> torch.Tensor:
    """One colour jitter applied to every frame of a snippet, with torchvision's definitions.

    Args:
        frames: ``[N, 3, H, W]`` RGB in [0, 1].
        brightness, contrast, saturation: factors (1 leaves the frames as they are).
        hue: hue shift as a fraction of a turn, in [-0.5, 0.5].
        order: the order of the four operations (0 brightness, 1 contrast, 2 saturation, 3 hue).

    Returns:
        ``[N, 3, H, W]`` in [0, 1].
    """
    out = frames
    for op in order:
        if op == 0:
            out = (out * brightness).clamp(0.0, 1.0)
        elif op == 1:  # blend with each frame's mean grey level
            mean = _grey(out).mean(dim=(-3, -2, -1), keepdim=True)
            out = (contrast * out + (1.0 - contrast) * mean).clamp(0.0, 1.0)
        elif op == 2:
            out = (saturation * out + (1.0 - saturation) * _grey(out)).clamp(0.0, 1.0)
        elif op == 3:
            out = adjust_hue(out, 2.0 * math.pi * hue).clamp(0.0, 1.0)
        else:
            raise ValueError(f"order: operations are 0..3, got {op}")
    return out


def flip_snippet(frames: torch.Tensor, K: torch.Tensor, poses: torch.Tensor) -> tuple[torch.Tensor, ...]:
    """Mirror a snippet left-right: images, intrinsics (u -> W - 1 - u) and poses (x -> -x).

    Args:
        frames: ``[N, 3, H, W]``.
        K: ``[3, 3]``.
        poses: ``[N, 4, 4]`` camera-to-world poses (NaN stays NaN).

    Returns:
        ``(frames, K, poses)`` of the mirrored snippet: the mirror image of the same scene, seen by
        the mirrored camera along the mirrored path, so the geometry stays consistent.
    """
    width = frames.shape[-1]
    mirror_px = torch.tensor([[-1.0, 0.0, width - 1.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], dtype=K.dtype)
    flip3 = torch.diag(torch.tensor([-1.0, 1.0, 1.0], dtype=K.dtype))
    mirror = _MIRROR.to(poses.dtype)
    return frames.flip(-1), mirror_px @ K @ flip3, mirror @ poses @ mirror


def derived_seed(*parts: int) -> int:
    """A 63-bit seed determined by ``parts`` alone (e.g. run seed, epoch, index), for a ``torch.Generator``."""
    digest = hashlib.sha256(":".join(str(int(p)) for p in parts).encode()).digest()
    return int.from_bytes(digest[:8], "little") >> 1


class SeededSampler(DistributedSampler):
    """Shuffled ``(index, item_seed)`` pairs, both functions of (seed, epoch) only.

    A ``DistributedSampler`` (so Lightning keeps it under DDP instead of replacing it), shuffled with
    ``seed + epoch`` as torch's is; ``set_epoch`` is called by Lightning before every epoch.

    Args:
        dataset: the dataset (its length).
        seed: the run's seed.
        num_replicas, rank: the DDP split (1 and 0 on one device).
        shuffle: permute the indices every epoch.
    """

    def __init__(
        self, dataset: Dataset, seed: int, *, num_replicas: int = 1, rank: int = 0, shuffle: bool = True
    ) -> None:
        super().__init__(dataset, num_replicas=num_replicas, rank=rank, shuffle=shuffle, seed=seed)

    def __iter__(self) -> Iterator[tuple[int, int]]:  # type: ignore[override]
        for index in super().__iter__():
            yield index, derived_seed(self.seed, self.epoch, index)


class SnippetDataset(Dataset):
    """Every window of ``snippet_length`` consecutive frames of the given sources.

    Args:
        sources: the sources to draw from.
        snippet_length: frames per item (the paper's N = 7).
        height, width: working size (sources of another size are resized, K scaled); ``None``: the
            sources' own size (then all sources must share it).
        step: frames between the starts of consecutive windows.
        augment: Monodepth2's colour jitter and flip (see the module docstring).

    Items: ``dataset[index]`` or ``dataset[(index, seed)]`` (the augmentation drawn from ``seed``).
    """

    def __init__(
        self,
        sources: Sequence[Source],
        snippet_length: int = 7,
        height: int | None = None,
        width: int | None = None,
        *,
        step: int = 1,
        augment: bool = False,
    ) -> None:
        if not sources:
            raise ValueError("sources: expected at least one source")
        if snippet_length < 2:
            raise ValueError(f"snippet_length: expected at least 2 frames, got {snippet_length}")
        if step < 1:
            raise ValueError(f"step: expected a positive number of frames, got {step}")
        sizes = {src.image_size for src in sources}
        if (height is None or width is None) and len(sizes) > 1:
            raise ValueError(f"sources have different image sizes {sorted(sizes)}; give height and width")
        self.height, self.width = (height, width) if height and width else next(iter(sizes))
        self.sources = list(sources)
        self.snippet_length = int(snippet_length)
        self.augment = bool(augment)
        windows = []
        for k, src in enumerate(self.sources):
            for start in range(0, len(src) - self.snippet_length + 1, int(step)):
                windows.append((k, start))
        if not windows:
            raise ValueError(f"no source has {self.snippet_length} frames (lengths {[len(s) for s in self.sources]})")
        self.windows = windows
        self._envs: dict[int, VOSequenceEnv] = {}

    def __len__(self) -> int:
        return len(self.windows)

    def _env(self, k: int) -> VOSequenceEnv:
        if k not in self._envs:  # made lazily, so each DataLoader worker has its own
            self._envs[k] = VOSequenceEnv(self.sources[k], self.height, self.width)
        return self._envs[k]

    def __getitem__(self, key: int | tuple[int, int]) -> dict[str, Any]:
        index, seed = key if isinstance(key, tuple) else (key, None)
        k, start = self.windows[index]
        env = self._env(k)
        obs, info = env.reset(options={"start": start, "length": self.snippet_length})
        images, poses = [obs["image"]], [info.get("pose")]
        K = obs["intrinsics"]
        terminated = False
        action = np.zeros(6, np.float32)
        while not terminated:
            obs, _, terminated, _, info = env.step(action)
            if not terminated:  # the terminating step returns the last frame again
                images.append(obs["image"])
                poses.append(info.get("pose"))
        frames = torch.from_numpy(np.stack(images)).permute(0, 3, 1, 2).float().div_(255.0)
        has_pose = poses[0] is not None
        if has_pose:
            stacked = np.stack(poses)
            relative = torch.from_numpy(np.linalg.inv(stacked[0]) @ stacked).float()
        else:
            relative = torch.full((len(images), 4, 4), float("nan"))
        K_t = torch.from_numpy(K.copy())
        flipped = False
        inputs = frames
        if self.augment:
            gen = None if seed is None else torch.Generator().manual_seed(seed)
            if torch.rand((), generator=gen) < 0.5:
                frames, K_t, relative = flip_snippet(frames, K_t, relative)
                flipped = True
            inputs = frames
            if torch.rand((), generator=gen) < 0.5:
                factors = 0.8 + 0.4 * torch.rand(3, generator=gen)
                hue = float(0.2 * torch.rand((), generator=gen) - 0.1)
                order = torch.randperm(4, generator=gen).tolist()
                inputs = color_jitter(frames, *factors.tolist(), hue, order)
        return {
            "frames": frames,
            "frames_aug": inputs,
            "K": K_t,
            "poses": relative,
            "has_pose": torch.tensor(has_pose),
            "source": torch.tensor(k),
            "start": torch.tensor(start),
            "flipped": torch.tensor(flipped),
        }

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_envs"] = {}
        return state


class LongSequenceDataset(SnippetDataset):
    """Windows of ``num_snippets`` snippets of ``snippet_length`` frames sharing end frames.

    With the paper's M = 16 and N = 7 an item has M (N - 1) + 1 = 97 frames; snippet m is frames
    m (N - 1) ... m (N - 1) + N - 1 of it (``snippet_starts``).

    Args:
        sources: the sources to draw from.
        num_snippets: M.
        snippet_length: N.
        height, width, step, augment: as for :class:`SnippetDataset` (``step`` defaults to one
            snippet, N - 1 frames).
    """

    def __init__(
        self,
        sources: Sequence[Source],
        num_snippets: int = 16,
        snippet_length: int = 7,
        height: int | None = None,
        width: int | None = None,
        *,
        step: int | None = None,
        augment: bool = False,
    ) -> None:
        if num_snippets < 1 or snippet_length < 2:
            raise ValueError(
                f"num_snippets >= 1 and snippet_length >= 2 expected, got {num_snippets}, {snippet_length}"
            )
        self.num_snippets = int(num_snippets)
        self.inner_length = int(snippet_length)
        total = self.num_snippets * (self.inner_length - 1) + 1
        super().__init__(sources, total, height, width, step=step or self.inner_length - 1, augment=augment)
        self.snippet_starts = torch.arange(self.num_snippets) * (self.inner_length - 1)


class SnippetDataModule(pl.LightningDataModule):
    """Train/val loaders of snippets (or long sequences) from lists of sources.

    Args:
        train_sources: sources for training (augmented, shuffled).
        val_sources: sources for validation (not augmented, in order); may be empty.
        snippet_length: N.
        num_snippets: ``None`` for N-frame snippets; M for long sequences of M snippets.
        height, width: working size.
        batch_size: items per batch.
        num_workers: DataLoader worker processes.
        augment: augment the training items.
        step: frames between window starts (default 1 for snippets, N - 1 for long sequences).
        seed: the seed of the training order and augmentation (:class:`SeededSampler`); None: the
            seed of ``pytorch_lightning.seed_everything`` (which ``build_trainer`` calls with
            ``config.optim.seed``), else 0.
    """

    def __init__(
        self,
        train_sources: Sequence[Source],
        val_sources: Sequence[Source] = (),
        *,
        snippet_length: int = 7,
        num_snippets: int | None = None,
        height: int | None = None,
        width: int | None = None,
        batch_size: int = 2,
        num_workers: int = 0,
        augment: bool = True,
        step: int | None = None,
        seed: int | None = None,
    ) -> None:
        super().__init__()
        self.seed = seed
        self.train_sources, self.val_sources = list(train_sources), list(val_sources)
        self.snippet_length, self.num_snippets = snippet_length, num_snippets
        self.height, self.width = height, width
        self.batch_size, self.num_workers = batch_size, num_workers
        self.augment, self.step = augment, step
        self.train_set: SnippetDataset | None = None
        self.val_set: SnippetDataset | None = None

    def _dataset(self, sources: list[Source], augment: bool) -> SnippetDataset:
        if self.num_snippets is None:
            return SnippetDataset(
                sources, self.snippet_length, self.height, self.width, step=self.step or 1, augment=augment
            )
        return LongSequenceDataset(
            sources, self.num_snippets, self.snippet_length, self.height, self.width, step=self.step, augment=augment
        )

    def setup(self, stage: str | None = None) -> None:
        if self.train_set is None and self.train_sources:
            self.train_set = self._dataset(self.train_sources, self.augment)
        if self.val_set is None and self.val_sources:
            self.val_set = self._dataset(self.val_sources, False)

    def train_dataloader(self) -> DataLoader:
        if self.train_set is None:
            raise RuntimeError("SnippetDataModule: no training sources (or setup() not called)")
        seed = self.seed if self.seed is not None else int(os.environ.get("PL_GLOBAL_SEED", 0))
        split = {}
        if torch.distributed.is_available() and torch.distributed.is_initialized():
            split = {"num_replicas": torch.distributed.get_world_size(), "rank": torch.distributed.get_rank()}
        return DataLoader(
            self.train_set,
            batch_size=self.batch_size,
            sampler=SeededSampler(self.train_set, seed, **split),
            num_workers=self.num_workers,
            drop_last=len(self.train_set) >= self.batch_size,
            persistent_workers=self.num_workers > 0,
            # workers' seeds from the run's seed, not from the global generator (items do not use them)
            generator=torch.Generator().manual_seed(seed),
        )

    def val_dataloader(self) -> DataLoader | list:
        if self.val_set is None:
            return []
        return DataLoader(self.val_set, batch_size=self.batch_size, shuffle=False, num_workers=self.num_workers)
