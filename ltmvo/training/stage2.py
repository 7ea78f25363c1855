"""Stage 2 (Zou et al., Sec. 3.3, eq. 10): only the second layer trains, with L_long on long windows.

A window is M snippets of N frames sharing end frames, M(N-1)+1 frames read from a
:mod:`~ltmvo.training.feature_cache` (16 snippets of 7 frames: 97). The second layer starts from a
fresh state at the window's first frame s and carries its ConvLSTM state and memory across the
snippets; its anchor is re-set every N-1 frames, so for snippet m (anchor a = s + m(N-1)) it predicts
T^_{a->t}, t = a+1 .. a+N-1, from the cached first-layer states, PEnc(I_a, I_t), DEnc(I_a), DEnc(I_t).
The loss warps I_t into the anchor with the anchor's cached disparity:

    L_long = 1/(M(N-1)) sum_m sum_t rho(I_a, I_{t->a}).

Memory (docs/design.md, "Stage-2 memory"): the recurrent chain is run once with its graph, producing the
6-vectors of every T^_{a->t}; each frame's warping loss is then back-propagated to a detached leaf
copy of its 6-vector only (its image graph is freed at once), and finally the collected pose
gradients go through the recurrent chain in one ``backward(poses, grads)``. The gradients are those
of the plain full-graph backward of L_long, but memory grows with the recurrent state, not with the
images. Truncated back-propagation through time (``Stage2Config.truncate_every``) detaches the state
every k snippets.

Everything but the second layer (``model.pose_net.second``: fusion, ConvLSTM, g2) is frozen: it gets
no gradient, is not in the optimiser and is never run (its outputs come from the cache), so its
weights and BatchNorm statistics stay bit-identical.

Reproducibility: the training order (:class:`EpochShuffle`) and the auto-mask's tie-breaking noise
depend only on the seed, the epoch and the step, so on the CPU a run resumed from ``last.ckpt``
equals an uninterrupted one. Under DDP (``devices=2, strategy="ddp"``) Lightning splits the windows
across ranks and the single ``backward(poses, grads)`` per step is what DDP's gradient
synchronisation expects.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytorch_lightning as pl
import torch
from torch.utils.data import DataLoader, Sampler

from ltmvo.checkpoints import LIGHTNING_STAGE_KEY, load_model, save_checkpoint, state_dict_hash
from ltmvo.config import ConfigError, ExperimentConfig, LossConfig
from ltmvo.errors import ShapeError, check_shape
from ltmvo.geometry import se3
from ltmvo.losses.objectives import long_term_frame_loss
from ltmvo.nn.memory import MemoryBuffer
from ltmvo.nn.recurrent_layers import SecondLayer, SecondLayerState
from ltmvo.nn.vo_model import VOModel
from ltmvo.training.feature_cache import CacheError, FeatureCache, WindowDataset
from ltmvo.training.optim import adam_with_step_decay
from ltmvo.training.trainer import build_trainer, last_checkpoint

__all__ = [
    "CacheDataModule",
    "EpochShuffle",
    "Stage2System",
    "long_term_loss",
    "second_layer_poses",
    "train_stage2",
]


def _detach(state: SecondLayerState) -> SecondLayerState:
    lstm = None if state.lstm is None else (state.lstm[0].detach(), state.lstm[1].detach())
    memory = MemoryBuffer(state.memory.capacity, tuple(s.detach() for s in state.memory.slots))
    return SecondLayerState(lstm, memory)


def second_layer_poses(
    second: SecondLayer, window: Mapping[str, torch.Tensor], snippet_length: int, *, truncate_every: int | None = None
) -> torch.Tensor:
    """Run the second layer over a window of cached inputs, re-anchoring every N-1 frames.

    Args:
        second: the second layer.
        window: a batch of :class:`~ltmvo.training.feature_cache.CachedWindow` dicts:
            ``"first_hidden"`` ``[B, L, C1, h, w]``, ``"pose_features"`` ``[B, L, Cp, h, w]`` and
            ``"depth_features"`` ``[B, L, Cd, hd, wd]`` (the latter two when the layer fuses them)
            and ``"first_rel_vec"`` ``[B, L, 6]`` (for a residual layer); L = M(N-1)+1, row j is the
            window's frame j.
        snippet_length: N.
        truncate_every: detach the recurrent state (ConvLSTM and memory) after every this many
            snippets; None keeps the whole chain.

    Returns:
        ``[B, M, N-1, 6]``: entry ``[:, m, j]`` is the 6-vector of T^_{a->a+j+1}, a = m(N-1).
    """
    hidden = window["first_hidden"]
    check_shape(hidden, ["B", "L", second.first_hidden_channels, "h", "w"], "window['first_hidden']")
    batch, length = hidden.shape[:2]
    step = snippet_length - 1
    if snippet_length < 2 or length < snippet_length or (length - 1) % step:
        raise ShapeError(f"window: expected M * {step} + 1 frames (N = {snippet_length}), got {length}")
    if truncate_every is not None and truncate_every < 1:
        raise ValueError(f"truncate_every: expected >= 1 or None, got {truncate_every}")
    pose = window.get("pose_features") if second.use_pose_features else None
    depth = window.get("depth_features") if second.use_depth_features else None
    first_rel = window.get("first_rel_vec") if second.residual else None
    if second.residual and first_rel is None:
        raise ValueError("window['first_rel_vec']: required by a residual second layer (a cache extracted for it)")
    snippets = (length - 1) // step
    state = second.init_state()
    vecs = []
    for m in range(snippets):
        a = m * step
        state = second.reanchored(state)  # each snippet's poses start from its own anchor
        for t in range(a + 1, a + step + 1):
            vec, _, state = second.step(
                hidden[:, t],
                state,
                pose_feature=None if pose is None else pose[:, t],
                depth_anchor=None if depth is None else depth[:, a],
                depth_current=None if depth is None else depth[:, t],
                first_rel_vec=None if first_rel is None else first_rel[:, t],
            )
            vecs.append(vec)
        if truncate_every is not None and (m + 1) % truncate_every == 0:
            state = _detach(state)
    return torch.stack(vecs, 1).view(batch, snippets, step, 6)


def long_term_loss(
    vecs: torch.Tensor,
    images: torch.Tensor,
    anchor_disps: torch.Tensor,
    K: torch.Tensor,
    weights: LossConfig,
    *,
    pose_gradients: bool = True,
) -> tuple[torch.Tensor, torch.Tensor | None]:
    """L_long (paper eq. 10) frame by frame, with its gradient with respect to every pose 6-vector.

    Equals :func:`ltmvo.losses.objectives.long_term_objective` on ``se3.from_vec(vecs)``; only one
    frame's image graph exists at a time.

    Args:
        vecs: ``[B, M, N-1, 6]`` second-layer pose vectors (values only; their graph is not used).
        images: ``[B, M(N-1)+1, 3, H, W]`` the window's frames in [0, 1].
        anchor_disps: ``[B, M, 1, h, w]`` the anchors' disparities.
        K: ``[B, 3, 3]`` intrinsics.
        weights: loss settings (rho, auto-mask, depth range).
        pose_gradients: compute the gradients (False: the loss only, e.g. for validation).

    Returns:
        ``(loss, grads)``: the scalar L_long (detached) and d L_long / d vecs ``[B, M, N-1, 6]``
        (None when ``pose_gradients`` is False).
    """
    check_shape(vecs, ["B", "M", "S", 6], "vecs")
    batch, snippets, step = vecs.shape[:3]
    check_shape(images, [batch, snippets * step + 1, 3, "H", "W"], "images")
    check_shape(anchor_disps, [batch, snippets, 1, "h", "w"], "anchor_disps")
    check_shape(K, [batch, 3, 3], "K")
    scale = 1.0 / (snippets * step)
    grads = torch.zeros_like(vecs) if pose_gradients else None
    total = vecs.new_zeros(())
    for m in range(snippets):
        a = m * step
        for j in range(step):
            with torch.set_grad_enabled(pose_gradients):
                leaf = vecs[:, m, j].detach().requires_grad_(pose_gradients)
                loss = (
                    long_term_frame_loss(
                        images[:, a], images[:, a + j + 1], anchor_disps[:, m], se3.from_vec(leaf), K, weights
                    )
                    * scale
                )
                if grads is not None:
                    (grads[:, m, j],) = torch.autograd.grad(loss, leaf)
            total = total + loss.detach()
    return total, grads


def _window_batch(batch: Mapping[str, Any]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    for key in ("images", "anchor_disps", "first_hidden", "K"):
        if key not in batch:
            raise ShapeError(f"batch: missing {key!r} (keys: {sorted(batch)})")
    images = batch["images"]
    check_shape(images, ["B", "L", 3, "H", "W"], "batch['images']")
    # the cache holds uint8 images; convert on the device, 4x less to move
    images = images.float() / 255.0 if images.dtype == torch.uint8 else images.float()
    return images, batch["anchor_disps"].float(), batch["K"].float()


class Stage2System(pl.LightningModule):
    """Trains the second layer of a two-layer :class:`VOModel` with L_long on cached windows.

    Manual optimisation (the memory-saving backward of the module docstring): Adam over the second
    layer's parameters with ``config.stage2.lr``, multiplied by ``lr_drop_factor`` after
    ``lr_drop_epoch`` epochs; gradients clipped by global norm to ``config.optim.gradient_clip``
    when set. Logs ``"train/long"`` per step and ``"val/long"`` per epoch (with a validation cache).

    Args:
        model: the stage-1 networks (their config must equal ``config.model``); everything but
            ``model.pose_net.second`` is frozen here (``requires_grad_(False)``, eval mode).
        config: the experiment (``stage2`` enabled; N from ``config.data.snippet_length``).
    """

    def __init__(self, model: VOModel, config: ExperimentConfig) -> None:
        super().__init__()
        if not isinstance(config, ExperimentConfig):
            raise ConfigError(f"config: expected an ExperimentConfig, got {type(config).__name__}")
        if not config.stage2.enabled or not model.has_second_layer:
            raise ConfigError("config: stage 2 needs a two-layer model and config.stage2.enabled")
        if model.config != config.model:
            raise ConfigError(f"model: built from {model.config}, but config.model is {config.model}")
        self.model = model
        self.config = config
        self.save_hyperparameters({"config": config.to_dict()})
        self.automatic_optimization = False
        self.model.requires_grad_(False)
        self.second.requires_grad_(True)
        self.train(self.training)

    @property
    def second(self) -> SecondLayer:
        """The trained part: ``model.pose_net.second``."""
        return self.model.pose_net.second  # type: ignore[union-attr,return-value]

    def train(self, mode: bool = True) -> Stage2System:
        super().train(mode)
        # the frozen networks are never run here; eval mode keeps any stray call from touching BatchNorm
        for name, module in self.model.named_children():
            if name != "pose_net":
                module.eval()
        for name, module in self.model.pose_net.named_children():
            if name != "second":
                module.eval()
        return self

    def poses(self, batch: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """The second layer's pose vectors of a window batch: ``[B, M, N-1, 6]`` (T^_{a->t})."""
        return second_layer_poses(
            self.second, batch, self.config.data.snippet_length, truncate_every=self.config.stage2.truncate_every
        )

    def training_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> torch.Tensor:
        images, disps, K = _window_batch(batch)
        optimizer = self.optimizers()
        vecs = self.poses(batch)
        with self._seeded(batch_idx):
            loss, grads = long_term_loss(vecs.detach(), images, disps, K, self.config.loss)
        optimizer.zero_grad()
        self.manual_backward(vecs, grads)  # vecs.backward(grads): through the recurrent chain once
        clip = self.config.optim.gradient_clip
        if clip is not None:
            self.clip_gradients(optimizer, gradient_clip_val=clip, gradient_clip_algorithm="norm")
        optimizer.step()
        self.log("train/long", loss, batch_size=images.shape[0], prog_bar=True, on_step=True, on_epoch=False)
        return loss

    def validation_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> torch.Tensor:
        images, disps, K = _window_batch(batch)
        with self._seeded(batch_idx):
            loss, _ = long_term_loss(self.poses(batch), images, disps, K, self.config.loss, pose_gradients=False)
        self.log("val/long", loss, batch_size=images.shape[0], on_epoch=True, sync_dist=True)
        return loss

    @contextlib.contextmanager
    def _seeded(self, batch_idx: int) -> Iterator[None]:
        # the auto-mask's tie-breaking noise comes from the global generator, which Lightning's
        # checkpoints do not restore: seeding it from the step makes a run resumed from last.ckpt
        # draw what the uninterrupted run drew
        devices = [self.device.index or 0] if self.device.type == "cuda" else []
        key = [self.config.optim.seed, self.global_step, batch_idx, self.global_rank, int(self.training)]
        with torch.random.fork_rng(devices=devices):
            torch.manual_seed(int(np.random.SeedSequence(key).generate_state(1)[0]))
            yield

    def save(self, path: str | os.PathLike[str], extra: dict[str, Any] | None = None) -> Path:
        """Write the model and config as a stage-2 checkpoint (:func:`~ltmvo.checkpoints.save_checkpoint`)."""
        return save_checkpoint(path, self.model, self.config, stage=2, extra=extra)

    def on_train_epoch_end(self) -> None:
        scheduler = self.lr_schedulers()
        if scheduler is not None:
            scheduler.step()  # manual optimisation: Lightning leaves the schedule to us

    def configure_optimizers(self) -> dict[str, Any]:
        cfg = self.config.stage2
        return adam_with_step_decay(self.second.parameters(), cfg.lr, cfg.lr_drop_epoch, cfg.lr_drop_factor)

    def on_fit_start(self) -> None:
        datamodule = getattr(self.trainer, "datamodule", None)
        if isinstance(datamodule, CacheDataModule):
            datamodule.check_model(self.model, self.config.data.snippet_length)

    def on_save_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        checkpoint[LIGHTNING_STAGE_KEY] = 2


class EpochShuffle(Sampler[int]):
    """A permutation of ``range(size)`` that depends only on ``seed`` and the epoch (Lightning calls
    :meth:`set_epoch`), so a resumed run sees the batches an uninterrupted one would."""

    def __init__(self, size: int, seed: int = 0) -> None:
        self.size, self.seed, self.epoch = size, seed, 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __len__(self) -> int:
        return self.size

    def __iter__(self) -> Iterator[int]:
        seed = int(np.random.SeedSequence([self.seed, self.epoch]).generate_state(1)[0])
        generator = torch.Generator().manual_seed(seed)
        return iter(torch.randperm(self.size, generator=generator).tolist())


class CacheDataModule(pl.LightningDataModule):
    """Stage-2 windows of M snippets from a training cache (and optionally a validation cache).

    Args:
        train_cache: the training cache directory.
        val_cache: a validation cache directory, or None.
        snippets: M.
        batch_size: windows per batch.
        num_workers: DataLoader workers.
        seed: the training order is a permutation drawn from ``seed`` and the epoch.
    """

    def __init__(
        self,
        train_cache: str | os.PathLike[str],
        val_cache: str | os.PathLike[str] | None = None,
        *,
        snippets: int,
        batch_size: int = 2,
        num_workers: int = 0,
        seed: int = 0,
    ) -> None:
        super().__init__()
        self.train_cache, self.val_cache = Path(train_cache), None if val_cache is None else Path(val_cache)
        self.snippets, self.batch_size, self.num_workers, self.seed = snippets, batch_size, num_workers, seed
        self.train_set: WindowDataset | None = None
        self.val_set: WindowDataset | None = None

    def setup(self, stage: str | None = None) -> None:
        if self.train_set is None:
            self.train_set = WindowDataset(FeatureCache(self.train_cache), self.snippets)
        if self.val_cache is not None and self.val_set is None:
            self.val_set = WindowDataset(FeatureCache(self.val_cache), self.snippets)

    def check_model(self, model: VOModel, snippet_length: int) -> None:
        """Refuse caches made with other frozen weights, model config or snippet length (CacheError)."""
        self.setup()
        for dataset in (self.train_set, self.val_set):
            if dataset is not None:
                dataset.cache.check_model(model, snippet_length=snippet_length)

    def _loader(self, dataset: WindowDataset, sampler: Sampler[int] | None) -> DataLoader:
        return DataLoader(
            dataset,
            batch_size=self.batch_size,
            sampler=sampler,
            num_workers=self.num_workers,
            persistent_workers=self.num_workers > 0,
        )

    def train_dataloader(self) -> DataLoader:
        self.setup()
        return self._loader(self.train_set, EpochShuffle(len(self.train_set), self.seed))  # type: ignore[arg-type]

    def val_dataloader(self) -> DataLoader | Sequence[DataLoader]:
        self.setup()
        return [] if self.val_set is None else self._loader(self.val_set, None)


def train_stage2(
    checkpoint: str | os.PathLike[str],
    cache: str | os.PathLike[str],
    out_dir: str | os.PathLike[str],
    *,
    config: ExperimentConfig | None = None,
    val_cache: str | os.PathLike[str] | None = None,
    resume: bool = True,
    sequences: Sequence[str] | None = None,
    **trainer_kwargs: Any,
) -> Path:
    """Stage 2 from a stage-1 checkpoint and its feature cache; writes ``out_dir/stage2.pt``.

    Args:
        checkpoint: the stage-1 checkpoint (``.pt`` or Lightning ``.ckpt``) the cache was made from.
        cache: its training feature cache (:func:`~ltmvo.training.feature_cache.extract`).
        out_dir: the run directory (see :func:`~ltmvo.training.trainer.build_trainer`).
        config: the experiment (default: the checkpoint's); its model config must be the checkpoint's.
        val_cache: an optional validation cache.
        resume: continue from ``out_dir/checkpoints/last.ckpt`` when it exists.
        sequences: the cached sequences to train on (a run's own); None: every sequence of ``cache``.
            Other folders under ``cache`` are then never read.
        **trainer_kwargs: passed to :func:`~ltmvo.training.trainer.build_trainer` (accelerator,
            devices, strategy, max_steps, callbacks, quiet, logger); epochs default to
            ``config.stage2.epochs``.

    Returns:
        the path of the stage-2 checkpoint (written by global rank 0).
    """
    model, stored = load_model(checkpoint)
    config = stored if config is None else config
    stage1_hash = state_dict_hash(model.state_dict())
    system = Stage2System(model, config)
    data = CacheDataModule(
        cache,
        val_cache,
        snippets=config.stage2.snippets,
        batch_size=config.data.batch_size,
        num_workers=config.data.num_workers,
        seed=config.optim.seed,
    )
    data.check_model(model, config.data.snippet_length)  # before any device is set up
    if sequences is not None:
        wanted, train_set = set(sequences), data.train_set
        missing = sorted(wanted - set(train_set.cache.sequences))
        if missing:
            raise CacheError(f"{cache}: no cached sequence {', '.join(missing)} (cached: {train_set.cache.sequences})")
        train_set.index = [(name, start) for name, start in train_set.index if name in wanted]
        if not train_set.index:
            raise CacheError(f"{cache}: no sequence of {sorted(wanted)} has the {train_set.length} frames of a window")
    trainer_kwargs.setdefault("max_epochs", config.stage2.epochs)
    trainer_kwargs.setdefault("steps_per_epoch", config.stage2.steps_per_epoch)
    trainer = build_trainer(config, out_dir, **trainer_kwargs)
    ckpt = last_checkpoint(out_dir) if resume else None
    trainer.fit(system, datamodule=data, ckpt_path=ckpt, weights_only=True)
    path = Path(out_dir) / "stage2.pt"
    if trainer.is_global_zero:
        extra = {"stage1_checkpoint": str(checkpoint), "stage1_state_dict_hash": stage1_hash, "cache": str(cache)}
        save_checkpoint(path, system.model, config, stage=2, extra=extra)
    return path
