"""ltmvo.training.feature_cache: extraction equals the streaming networks, resumes, refuses and detects."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace

import numpy as np
import pytest
import torch

from envs.sources.synthetic import SyntheticSource
from ltmvo.config import experiment_preset
from ltmvo.errors import DataError
from ltmvo.nn.vo_model import VOModel
from ltmvo.training.feature_cache import (
    CacheError,
    CacheSequence,
    FeatureCache,
    WindowDataset,
    anchor_index,
    extract,
    verify_cache,
)

FRAMES = 25
CHUNK = 8  # chunks [0, 8), [8, 16), [16, 24), [24, 25): boundaries inside and at snippets


@pytest.fixture(scope="module")
def model() -> VOModel:
    torch.manual_seed(0)
    return VOModel.from_config(experiment_preset("two_stage", "smoke").model).eval()


@pytest.fixture(scope="module")
def sequence() -> CacheSequence:
    src = SyntheticSource(seed=3, length=FRAMES, height=64, width=128)
    return CacheSequence("synthetic-03", [src[i].image for i in range(FRAMES)], src.K)


@pytest.fixture(scope="module")
def cache_root(model, sequence, tmp_path_factory):
    root = tmp_path_factory.mktemp("cache")
    extract(model, [sequence], root, chunk_size=CHUNK)
    return root


def _images(sequence: CacheSequence) -> torch.Tensor:
    return torch.from_numpy(np.stack(list(sequence.frames))).permute(0, 3, 1, 2).float() / 255.0


def test_anchor_index_is_the_last_multiple_of_n_minus_1_before_t():
    assert [anchor_index(t, 7) for t in range(1, 14)] == [0] * 6 + [6] * 6 + [12]
    with pytest.raises(ValueError, match="t"):
        anchor_index(0, 7)


def test_cache_equals_the_streaming_networks(model, sequence, cache_root):
    """H_t from RecurrentPoseNet.step run continuously, PEnc(I_a(t), I_t), DEnc and disparity."""
    cache = FeatureCache(cache_root)
    window = cache.load_window(sequence.name, 0, FRAMES)
    x = _images(sequence)
    pose_net = model.pose_net
    with torch.no_grad():
        disps, feats = model.depth_net(x)
        depth = feats[-1]
        state = pose_net.init_state(x[:1], depth[:1])
        hidden = [torch.zeros_like(window.first_hidden[:1])]
        pairs = [torch.zeros_like(window.pose_features[:1])]
        for t in range(1, FRAMES):
            _, state = pose_net.step(x[t : t + 1], state, depth[t : t + 1])
            hidden.append(state.first[0])
            pairs.append(pose_net.encoder(x[anchor_index(t, 7)][None], x[t][None]))
            if t % 6 == 0:
                state = pose_net.reanchor(state)
    assert torch.equal(window.images, (x * 255).round().to(torch.uint8))
    torch.testing.assert_close(window.first_hidden, torch.cat(hidden), atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(window.pose_features, torch.cat(pairs), atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(window.depth_features, depth, atol=1e-5, rtol=1e-4)
    # float16 disparity: half a unit in the last place of values in (0, 1)
    torch.testing.assert_close(window.anchor_disps, disps[0][0 : FRAMES - 1 : 6], atol=5e-4, rtol=0)
    assert window.first_hidden[1:].abs().sum(dim=(1, 2, 3)).min() > 0
    torch.testing.assert_close(window.K, torch.tensor(sequence.K, dtype=torch.float32))


def test_windows_start_at_anchors_and_span_chunks(sequence, cache_root):
    cache = FeatureCache(cache_root)
    assert cache.windows(13) == [(sequence.name, 0), (sequence.name, 6), (sequence.name, 12)]
    assert cache.windows(25) == [(sequence.name, 0)]
    assert cache.windows(31) == []
    for bad in (12, 14, 1):
        with pytest.raises(ValueError, match="length"):
            cache.windows(bad)
    with pytest.raises(ValueError, match="start"):
        cache.load_window(sequence.name, 3, 13)
    with pytest.raises(ValueError, match="start"):
        cache.load_window(sequence.name, 18, 13)
    whole = cache.load_window(sequence.name, 0, FRAMES)
    part = cache.load_window(sequence.name, 6, 13)  # frames 6..18 lie in three chunks
    assert torch.equal(part.first_hidden, whole.first_hidden[6:19])
    assert torch.equal(part.pose_features, whole.pose_features[6:19])
    assert torch.equal(part.images, whole.images[6:19])
    assert torch.equal(part.anchor_disps, whole.anchor_disps[1:3])
    assert part.anchor_disps.shape == (2, 1, 64, 128)


def test_interrupted_extraction_resumes_to_the_uninterrupted_result(model, sequence, cache_root, tmp_path):
    written = []

    def stop_after_two(name, k, total):
        written.append(k)
        if len(written) == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        extract(model, [sequence], tmp_path, chunk_size=CHUNK, on_chunk=stop_after_two)
    assert not (tmp_path / sequence.name / "manifest.json").exists()
    with pytest.raises(CacheError, match="incomplete"):
        FeatureCache(tmp_path)
    resumed = []
    extract(model, [sequence], tmp_path, chunk_size=CHUNK, on_chunk=lambda n, k, total: resumed.append(k))
    assert written == [0, 1] and resumed == [2, 3]  # the complete chunks were not recomputed
    fresh = json.loads((cache_root / sequence.name / "manifest.json").read_text())
    again = json.loads((tmp_path / sequence.name / "manifest.json").read_text())
    assert again == fresh  # same shapes and the same sha256 of every chunk file: bit-identical
    extract(model, [sequence], tmp_path, chunk_size=CHUNK, on_chunk=lambda *a: pytest.fail("recomputed"))


def test_a_cache_of_another_checkpoint_is_refused(model, sequence, cache_root):
    other = VOModel.from_config(model.config)
    other.load_state_dict(model.state_dict())
    with torch.no_grad():
        next(other.depth_net.encoder.parameters()).add_(1e-3)
    with pytest.raises(CacheError, match="state_dict_hash") as info:
        extract(other, [sequence], cache_root, chunk_size=CHUNK)
    assert str(cache_root / sequence.name) in str(info.value)
    cache = FeatureCache(cache_root)
    with pytest.raises(CacheError, match="frozen_hash"):
        cache.check_model(other)
    # stage 2 changes the second layer only: that model still matches its cache
    trained = VOModel.from_config(model.config)
    trained.load_state_dict(model.state_dict())
    with torch.no_grad():
        for p in trained.pose_net.second.parameters():
            p.add_(0.1)
    cache.check_model(trained, snippet_length=7)


def test_a_changed_config_is_refused(model, sequence, cache_root):
    with pytest.raises(CacheError, match="snippet_length: cache has 7, expected 5"):
        extract(model, [sequence], cache_root, snippet_length=5, chunk_size=CHUNK)
    warmer = VOModel.from_config(replace(model.config, memory_temperature=2.0))
    warmer.load_state_dict(model.state_dict())  # same weights, other config
    with pytest.raises(CacheError, match="model_config.memory_temperature"):
        extract(warmer, [sequence], cache_root, chunk_size=CHUNK)
    with pytest.raises(CacheError, match="model_config.memory_temperature"):
        FeatureCache(cache_root).check_model(warmer)
    with pytest.raises(CacheError, match="snippet_length"):
        FeatureCache(cache_root).check_model(model, snippet_length=5)
    shorter = CacheSequence(sequence.name, list(sequence.frames)[:20], sequence.K)
    with pytest.raises(CacheError, match="num_frames"):
        extract(model, [shorter], cache_root, chunk_size=CHUNK)


@pytest.mark.parametrize("damage", ["flip", "truncate"])
def test_a_corrupt_chunk_is_detected_and_extract_repairs_it(model, sequence, cache_root, tmp_path, damage):
    root = tmp_path / "cache"
    shutil.copytree(cache_root, root)
    chunk = root / sequence.name / "c00001.first_hidden.npy"
    data = bytearray(chunk.read_bytes())
    if damage == "flip":
        data[-3] ^= 0x10
    else:
        data = data[: len(data) - 64]
    chunk.write_bytes(bytes(data))
    cache = FeatureCache(root)
    cache.load_window(sequence.name, 18, 7)  # chunk 1 is not read
    with pytest.raises(CacheError, match=r"c00001\.first_hidden\.npy.*corrupt"):
        cache.load_window(sequence.name, 6, 7)
    with pytest.raises(CacheError, match="corrupt"):
        FeatureCache(root).verify_all()
    redone = []
    extract(model, [sequence], root, chunk_size=CHUNK, on_chunk=lambda n, k, total: redone.append(k))
    assert redone == [1]
    FeatureCache(root).verify_all()
    assert torch.equal(
        FeatureCache(root).load_window(sequence.name, 0, FRAMES).first_hidden,
        FeatureCache(cache_root).load_window(sequence.name, 0, FRAMES).first_hidden,
    )


def _copy(cache_root, tmp_path):
    root = tmp_path / "cache"
    shutil.copytree(cache_root, root)
    return root


def _extract_counting(model, sequence, root) -> list[int]:
    redone = []
    extract(model, [sequence], root, chunk_size=CHUNK, on_chunk=lambda n, k, total: redone.append(k))
    return redone


def test_extract_rewrites_a_manifest_that_disagrees_with_the_chunk_records(model, sequence, cache_root, tmp_path):
    root = _copy(cache_root, tmp_path)
    path = root / sequence.name / "manifest.json"
    original = json.loads(path.read_text())
    edited = json.loads(path.read_text())
    edited["chunks"][1]["files"]["first_hidden"]["sha256"] = "0" * 64
    path.write_text(json.dumps(edited))
    with pytest.raises(CacheError, match=r"c00001\.json: chunk record disagrees with manifest\.json.*run extract"):
        verify_cache(root)
    assert _extract_counting(model, sequence, root) == []  # the chunks are sound: only the manifest is redone
    assert json.loads(path.read_text()) == original
    verify_cache(root)

    del edited["chunks"][3]  # a manifest that lost a chunk
    path.write_text(json.dumps(edited))
    with pytest.raises(CacheError, match="do not cover frames"):
        verify_cache(root)
    assert _extract_counting(model, sequence, root) == [] and json.loads(path.read_text()) == original
    written = path.stat().st_mtime_ns
    assert _extract_counting(model, sequence, root) == [] and path.stat().st_mtime_ns == written  # agrees: kept


@pytest.mark.parametrize("damage", ["manifest", "record", "first_cell"])
def test_extract_re_creates_whatever_verification_reports(model, sequence, cache_root, tmp_path, damage):
    root = _copy(cache_root, tmp_path)
    seq_dir = root / sequence.name
    original = json.loads((seq_dir / "manifest.json").read_text())
    if damage == "manifest":  # unreadable: re-created from the chunk records, nothing recomputed
        (seq_dir / "manifest.json").write_text('{"chunks": [')
        with pytest.raises(CacheError, match=r"manifest\.json: unreadable"):
            verify_cache(root)
        expected = []
    elif damage == "record":
        (seq_dir / "c00002.json").unlink()
        with pytest.raises(CacheError, match=r"c00002\.json: chunk record missing"):
            verify_cache(root)
        expected = [2]
    else:  # not an array stage 2 reads, but what a resumed extraction continues from
        (seq_dir / "c00000.first_cell.npy").write_bytes(b"\x93NUMPY garbage")
        with pytest.raises(CacheError, match=r"c00000\.first_cell\.npy: corrupt chunk"):
            verify_cache(root)
        expected = [0]
    assert _extract_counting(model, sequence, root) == expected
    assert json.loads((seq_dir / "manifest.json").read_text()) == original
    cache = verify_cache(root)
    assert torch.equal(
        cache.load_window(sequence.name, 0, FRAMES).first_hidden,
        FeatureCache(cache_root).load_window(sequence.name, 0, FRAMES).first_hidden,
    )


def test_sequences_are_split_across_ranks(model, tmp_path):
    src = SyntheticSource(seed=1, length=7, height=64, width=64)
    frames = [src[i].image for i in range(7)]
    seqs = [CacheSequence(f"s{i}", frames, src.K) for i in range(3)]
    rank0 = extract(model, seqs, tmp_path, rank=0, world_size=2, chunk_size=6)
    rank1 = extract(model, seqs, tmp_path, rank=1, world_size=2, chunk_size=6)
    assert [p.name for p in rank0] == ["s0", "s2"] and [p.name for p in rank1] == ["s1"]
    cache = FeatureCache(tmp_path)
    assert cache.sequences == ["s0", "s1", "s2"]
    assert torch.equal(cache.load_window("s0", 0, 7).first_hidden, cache.load_window("s1", 0, 7).first_hidden)
    with pytest.raises(ValueError, match="rank"):
        extract(model, seqs, tmp_path, rank=2, world_size=2)
    with pytest.raises(ValueError, match="duplicate"):
        extract(model, seqs + seqs[:1], tmp_path)


def test_bad_frames_are_refused_with_their_index(model, tmp_path):
    good = np.zeros((64, 64, 3), np.uint8)
    K = np.eye(3)
    with pytest.raises(DataError, match="frame 2: expected an \\[H, W, 3\\] uint8 image, got float32"):
        extract(model, [CacheSequence("a", [good, good, good.astype(np.float32)], K)], tmp_path / "a")
    with pytest.raises(DataError, match="frame 1: expected size"):
        extract(model, [CacheSequence("b", [good, np.zeros((64, 96, 3), np.uint8)], K)], tmp_path / "b")
    with pytest.raises(DataError, match="multiple of 32"):
        extract(model, [CacheSequence("c", [np.zeros((60, 64, 3), np.uint8)], K)], tmp_path / "c")
    with pytest.raises(ValueError, match="name"):
        extract(model, [CacheSequence("../x", [good], K)], tmp_path / "d")


def test_window_dataset_collates(sequence, cache_root):
    dataset = WindowDataset(cache_root, snippets=2)
    assert len(dataset) == 3
    batch = next(iter(torch.utils.data.DataLoader(dataset, batch_size=2)))
    assert batch["images"].shape == (2, 13, 3, 64, 128) and batch["images"].dtype == torch.uint8
    assert batch["anchor_disps"].shape == (2, 2, 1, 64, 128)
    assert batch["first_hidden"].shape[:2] == (2, 13) and batch["K"].shape == (2, 3, 3)
    with pytest.raises(CacheError, match="no sequence has"):
        WindowDataset(cache_root, snippets=5)


def test_ablations_store_only_what_the_second_layer_reads(tmp_path):
    torch.manual_seed(0)
    cfg = experiment_preset("no_pose_features", "smoke").model
    model = VOModel.from_config(replace(cfg, use_depth_features=False)).eval()
    src = SyntheticSource(seed=2, length=7, height=64, width=64)
    extract(model, [CacheSequence("s", [src[i].image for i in range(7)], src.K)], tmp_path)
    window = FeatureCache(tmp_path).load_window("s", 0, 7)
    assert window.pose_features is None and window.depth_features is None
    assert set(window.as_dict()) == {"images", "anchor_disps", "first_hidden", "K"}
