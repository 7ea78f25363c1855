"""Snippet and long-sequence datasets drawn through the env, augmentation, the data module."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from envs.snippets import (
    LongSequenceDataset,
    SeededSampler,
    SnippetDataModule,
    SnippetDataset,
    color_jitter,
    flip_snippet,
)
from envs.sources import Resized, SyntheticSource, VideoFile
from ltmvo.geometry import camera, se3
from tests.envs.sources.test_sources_video import write_video


@pytest.fixture(scope="module")
def source() -> SyntheticSource:
    return SyntheticSource(seed=6, length=30, height=24, width=72)


def test_items_are_the_source_frames_with_k_and_relative_poses(source: SyntheticSource) -> None:
    data = SnippetDataset([source], snippet_length=7, step=3)
    assert len(data) == (30 - 7) // 3 + 1
    item = data[2]
    start = int(item["start"])
    assert start == 6 and int(item["source"]) == 0 and bool(item["has_pose"]) and not bool(item["flipped"])
    frames = item["frames"]
    assert frames.shape == (7, 3, 24, 72) and frames.dtype == torch.float32
    for i in range(7):
        expected = torch.from_numpy(source.image(start + i)).permute(2, 0, 1).float() / 255.0
        torch.testing.assert_close(frames[i], expected)
    torch.testing.assert_close(item["frames_aug"], frames)
    torch.testing.assert_close(item["K"], torch.from_numpy(source.K).float())
    expected_poses = np.linalg.inv(source.poses[start]) @ source.poses[start : start + 7]
    torch.testing.assert_close(item["poses"], torch.from_numpy(expected_poses).float(), atol=1e-5, rtol=0)
    torch.testing.assert_close(item["poses"][0], torch.eye(4), atol=1e-6, rtol=0)


def test_working_size_and_sources_without_ground_truth(source: SyntheticSource, tmp_path: Path) -> None:
    data = SnippetDataset([source], 3, height=12, width=36)
    item = data[0]
    assert item["frames"].shape == (3, 3, 12, 36)
    torch.testing.assert_close(item["K"], torch.from_numpy(Resized(source, 12, 36).K).float())
    video = VideoFile(write_video(tmp_path / "v.avi"), fov_deg=60.0)
    mixed = SnippetDataset([source, video], 4, height=12, width=36)
    last = mixed[len(mixed) - 1]
    assert int(last["source"]) == 1 and not bool(last["has_pose"]) and torch.isnan(last["poses"]).all()
    with pytest.raises(ValueError, match="different image sizes"):
        SnippetDataset([source, video], 4)
    with pytest.raises(ValueError, match="no source has 40 frames"):
        SnippetDataset([source], 40)


def _warp_error(frames: torch.Tensor, depth0: torch.Tensor, K: torch.Tensor, poses: torch.Tensor) -> float:
    T = se3.relative(poses[0].double(), poses[1].double())[None]  # T_{0->1}
    warped, valid = camera.inverse_warp(frames[1:2].double(), depth0[None, None].double(), T, K[None].double())
    error = (warped - frames[0:1].double()).abs().mean(1)
    return float(error[valid[:, 0]].mean())


def test_a_flipped_snippet_is_still_geometrically_consistent() -> None:
    src = SyntheticSource(seed=3, length=200, height=64, width=208)
    # In a turn, where the mirrored motion (yaw and drift to the other side) differs from the original.
    turn = [float(se3.rotation_angle(se3.relative(*torch.from_numpy(src.poses[i : i + 2])))) for i in range(199)]
    start = int(np.argmax(turn))
    assert turn[start] > 0.01
    frames = torch.stack([torch.from_numpy(src.image(start + i)).permute(2, 0, 1).float() / 255 for i in range(2)])
    K = torch.from_numpy(src.K)
    poses = torch.from_numpy(np.linalg.inv(src.poses[start]) @ src.poses[start : start + 2])
    depth = torch.from_numpy(src.depth(start))
    f_frames, f_K, f_poses = flip_snippet(frames, K, poses)
    torch.testing.assert_close(f_frames, frames.flip(-1))
    assert f_K[0, 2] == pytest.approx(207 - K[0, 2].item()) and f_K[0, 0] == K[0, 0]
    plain = _warp_error(frames, depth, K, poses)
    flipped = _warp_error(f_frames, depth.flip(-1), f_K, f_poses)
    # The mirrored snippet is the mirror image of a consistent one: the same error, pixel for pixel.
    assert plain < 4.0 / 255 and abs(flipped - plain) < 1e-9
    # Flipping the images but not the poses breaks the consistency (the test can fail).
    assert _warp_error(f_frames, depth.flip(-1), f_K, poses) > 3 * flipped


def test_color_jitter_definitions() -> None:
    frames = torch.rand(3, 3, 8, 10)
    frames[1] = frames[0]
    torch.testing.assert_close(color_jitter(frames, 1.0, 1.0, 1.0, 0.0), frames, atol=1e-5, rtol=0)
    torch.testing.assert_close(color_jitter(frames, 1.2, 1.0, 1.0, 0.0, order=[0]), (frames * 1.2).clamp(0, 1))
    grey = color_jitter(frames, 1.0, 1.0, 0.0, 0.0, order=[2])
    torch.testing.assert_close(grey[:, 0], grey[:, 1])
    out = color_jitter(frames, 0.9, 1.15, 0.85, 0.07, order=[3, 1, 0, 2])
    torch.testing.assert_close(out[0], out[1])  # one jitter for the whole snippet
    assert not torch.allclose(out[0], frames[0], atol=1e-3) and 0.0 <= out.min() and out.max() <= 1.0


def test_augmentation_changes_inputs_not_loss_frames(source: SyntheticSource) -> None:
    data = SnippetDataset([source], 4, augment=True)
    plain = SnippetDataset([source], 4)
    torch.manual_seed(0)
    items = [data[i] for i in range(12)]
    flipped = [bool(it["flipped"]) for it in items]
    jittered = [not torch.equal(it["frames"], it["frames_aug"]) for it in items]
    assert any(flipped) and not all(flipped) and any(jittered) and not all(jittered)
    for i, it in enumerate(items):
        reference = plain[i]
        expected = reference["frames"].flip(-1) if it["flipped"] else reference["frames"]
        torch.testing.assert_close(it["frames"], expected)
    torch.manual_seed(0)
    torch.testing.assert_close(data[0]["frames_aug"], items[0]["frames_aug"])


def test_seeded_items_and_order_depend_on_seed_and_epoch_only(source: SyntheticSource) -> None:
    data = SnippetDataset([source], 4, augment=True)
    sampler = SeededSampler(data, seed=5)

    def epoch(e: int) -> list[tuple[int, int]]:
        sampler.set_epoch(e)
        torch.manual_seed(e + 100)  # the global generator's state must not matter
        return list(sampler)

    first = epoch(0)
    assert sorted(i for i, _ in first) == list(range(len(data)))
    assert epoch(0) == first and epoch(1) != first and [i for i, _ in epoch(1)] != [i for i, _ in first]
    assert list(SeededSampler(data, seed=6)) != first
    items = [data[key] for key in first[:8]]
    torch.manual_seed(123)
    again = [data[key] for key in first[:8]]
    for a, b in zip(items, again):
        assert bool(a["flipped"]) == bool(b["flipped"]) and torch.equal(a["frames_aug"], b["frames_aug"])
    flipped = {bool(it["flipped"]) for it in items}
    jittered = {not torch.equal(it["frames"], it["frames_aug"]) for it in items}
    assert flipped == {True, False} and jittered == {True, False}  # the seeds do vary the draws
    halves = [SeededSampler(data, seed=5, num_replicas=2, rank=r) for r in (0, 1)]
    split = [[i for i, _ in half] for half in halves]  # DistributedSampler's split, padded to equal halves
    assert len(split[0]) == len(split[1]) and set(split[0]) | set(split[1]) == set(range(len(data)))


def test_long_sequences_of_snippets_sharing_end_frames() -> None:
    src = SyntheticSource(seed=1, length=120, height=12, width=40)
    data = LongSequenceDataset([src], num_snippets=16, snippet_length=7)
    assert len(data) == (120 - 97) // 6 + 1
    item = data[1]
    assert item["frames"].shape == (97, 3, 12, 40) and int(item["start"]) == 6
    assert data.snippet_starts.tolist() == list(range(0, 91, 6))


def test_data_module_builds_loaders(source: SyntheticSource) -> None:
    other = SyntheticSource(seed=7, length=20, height=24, width=72)
    module = SnippetDataModule([source], [other], snippet_length=5, batch_size=2, step=4)
    module.setup("fit")
    loader = module.train_dataloader()
    assert isinstance(loader.sampler, SeededSampler) and loader.sampler.seed == 0
    batch = next(iter(loader))
    assert batch["frames"].shape == (2, 5, 3, 24, 72) and batch["K"].shape == (2, 3, 3)
    assert batch["poses"].shape == (2, 5, 4, 4) and batch["has_pose"].all()
    val = module.val_dataloader()
    assert len(val.dataset) == (20 - 5) // 4 + 1 and not val.dataset.augment
    long = SnippetDataModule(
        [SyntheticSource(seed=1, length=40, height=12, width=40)], num_snippets=3, snippet_length=7, batch_size=1
    )
    long.setup()
    assert next(iter(long.train_dataloader()))["frames"].shape == (1, 19, 3, 12, 40)
    assert long.val_dataloader() == []
