"""The synthetic source: exact geometry, photometric consistency, determinism, paths and split."""

from __future__ import annotations

import pickle

import cv2
import numpy as np
import pytest
import torch

from envs.sources.synthetic import SyntheticSource, kitti_like_intrinsics, synthetic_split
from envs.sources.synthetic.kernels_shade import sample_wrapped
from envs.sources.synthetic.path import CAMERA_HEIGHT, DrivingPath
from envs.sources.synthetic.render import VIEW_AHEAD, VIEW_BEHIND
from envs.sources.synthetic.scene import BOX_COLUMNS, CELL_LENGTH, StreetScene, noise_tiles
from ltmvo.geometry import camera, se3

C = {name: i for i, name in enumerate(BOX_COLUMNS)}


@pytest.fixture(scope="module")
def source() -> SyntheticSource:
    return SyntheticSource(seed=3, length=300, height=128, width=416)


def _to_tensor(image: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(image).permute(2, 0, 1)[None].double() / 255.0


def _warp_error(src: SyntheticSource, t: int, s: int, perturb: torch.Tensor | None = None) -> tuple[float, float]:
    """Mean |I_t - warp(I_s)| over pixels valid in both views and not occluded, and their fraction."""
    K = torch.from_numpy(src.K)[None]
    depth_t = torch.from_numpy(src.depth(t))[None, None].double()
    depth_s = torch.from_numpy(src.depth(s))[None, None].double()
    poses = torch.from_numpy(src.poses)
    T = se3.relative(poses[t], poses[s])[None]  # T_{t->s}
    if perturb is not None:
        T = se3.from_vec(perturb.double())[None] @ T
    warped, valid = camera.inverse_warp(torch.cat([_to_tensor(src.image(s)), depth_s], 1), depth_t, T, K)
    # A target point is seen in the source when the source's depth there is its own depth in s.
    points = camera.backproject(depth_t, K).flatten(2)
    z_in_s = (T[:, 2:3, :3] @ points + T[:, 2:3, 3:]).reshape(depth_t.shape)
    seen = (warped[:, 3:4] - z_in_s).abs() < 0.01 * z_in_s
    mask = (valid & seen)[0, 0]
    error = (warped[:, :3] - _to_tensor(src.image(t))).abs().mean(1)[0]
    return float(error[mask].mean()), float(mask.double().mean())


def test_warping_the_next_frame_with_true_depth_and_pose_reproduces_the_frame(source: SyntheticSource) -> None:
    errors, wrong = [], []
    for t in (20, 90, 160, 230):
        err, fraction = _warp_error(source, t, t + 1)
        assert fraction > 0.6, f"frame {t}: only {fraction:.0%} of the pixels are visible in frame {t + 1}"
        errors.append(err)
        # 0.3 degrees of yaw and 5 cm sideways: the sort of error a VO method must resolve.
        wrong.append(_warp_error(source, t, t + 1, torch.tensor([0.0, 0.005, 0.0, 0.05, 0.0, 0.0]))[0])
    # Within about one grey level (uint8 rounding and bilinear resampling of the source).
    assert max(errors) < 2.0 / 255, [round(e * 255, 2) for e in errors]
    assert min(w / e for w, e in zip(wrong, errors)) > 3.0, list(zip(errors, wrong))


def test_the_photometric_error_grows_with_the_pose_error(source: SyntheticSource) -> None:
    errors = [_warp_error(source, 60, 61, torch.tensor([0.0, a, 0.0, 0.0, 0.0, 0.0]))[0] for a in (0.0, 0.002, 0.01)]
    assert errors[0] < errors[1] < errors[2]


def _ray_cast_reference(src: SyntheticSource, index: int) -> np.ndarray:
    """Independent float64 ray cast: nearest of ground, backdrop and every box (no tiles, no culling)."""
    h, w = src.image_size
    pose = src.poses[index]
    rows, cols = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
    rays = np.linalg.inv(src.K) @ np.stack([cols.ravel(), rows.ravel(), np.ones(h * w)])
    d = pose[:3, :3] @ rays  # world directions with camera z = 1
    c = pose[:3, 3]
    scene = src.scene
    with np.errstate(divide="ignore", invalid="ignore"):
        t_ground = np.where(d[1] > 0, (scene.ground_y - c[1]) / d[1], np.inf)
        o = c[[0, 2]] - scene.backdrop_centre
        a = d[0] ** 2 + d[2] ** 2
        b = d[0] * o[0] + d[2] * o[1]
        t_back = (-b + np.sqrt(b * b - a * (o @ o - scene.backdrop_radius**2))) / a
        best = np.minimum(t_ground, t_back)
        arc = float(src.path.arc[index])
        for box in scene.boxes(arc - VIEW_BEHIND, arc + VIEW_AHEAD):
            e1 = box[[C["ex"], C["ez"]]]
            e2 = np.array([-e1[1], e1[0]])
            rel = c[[0, 2]] - box[[C["cx"], C["cz"]]]
            lo, hi = [], []
            for axis, half in ((e1, box[C["h1"]]), (e2, box[C["h2"]])):
                q = axis[0] * d[0] + axis[1] * d[2]
                ta, tb = (-half - axis @ rel) / q, (half - axis @ rel) / q
                lo.append(np.minimum(ta, tb))
                hi.append(np.maximum(ta, tb))
            ta, tb = (box[C["ytop"]] - c[1]) / d[1], (box[C["ybot"]] - c[1]) / d[1]
            lo.append(np.minimum(ta, tb))
            hi.append(np.maximum(ta, tb))
            t_in, t_out = np.max(lo, axis=0), np.min(hi, axis=0)
            hit = (t_in < t_out) & (t_in > 0)
            best = np.where(hit & (t_in < best), t_in, best)
    return best.reshape(h, w)


@pytest.mark.parametrize("index", [0, 75, 150])
def test_depth_is_the_exact_camera_z_of_the_nearest_surface(index: int) -> None:
    src = SyntheticSource(seed=4, length=200, height=24, width=72)
    reference = _ray_cast_reference(src, index)
    depth = src.depth(index)
    assert depth.dtype == np.float32 and depth.shape == (24, 72)
    assert np.isfinite(depth).all() and (depth > 0).all()
    np.testing.assert_allclose(depth, reference, rtol=2e-5)


def test_same_seed_same_frames_other_seed_other_frames() -> None:
    a = SyntheticSource(seed=7, length=30, height=32, width=104)
    b = SyntheticSource(seed=7, length=30, height=32, width=104)
    c = SyntheticSource(seed=8, length=30, height=32, width=104)
    np.testing.assert_array_equal(a.image(12), b.image(12))
    np.testing.assert_array_equal(a.depth(12), b.depth(12))
    np.testing.assert_array_equal(a.poses, b.poses)
    assert not np.array_equal(a.image(12), c.image(12))
    assert not np.allclose(a.poses, c.poses)
    # Frames do not depend on the order they are rendered in (lazy cells, caches).
    np.testing.assert_array_equal(b.image(29), SyntheticSource(seed=7, length=30, height=32, width=104).image(29))


@pytest.mark.parametrize("size", [(17, 41), (48, 160), (100, 100)])
def test_any_resolution_with_kitti_like_intrinsics(size: tuple[int, int]) -> None:
    h, w = size
    src = SyntheticSource(seed=1, length=5, height=h, width=w)
    frame = src[2]
    assert frame.image.shape == (h, w, 3) and frame.image.dtype == np.uint8
    assert frame.K.dtype == np.float64 and frame.pose.shape == (4, 4)
    np.testing.assert_allclose(frame.K, [[0.58 * w, 0, (w - 1) / 2], [0, 1.92 * h, (h - 1) / 2], [0, 0, 1]])
    np.testing.assert_array_equal(frame.K, kitti_like_intrinsics(h, w))
    assert frame.image.std() > 5.0  # textured, not a blank frame


def test_a_stopped_camera_sees_identical_frames() -> None:
    src = SyntheticSource(seed=0, length=900, height=24, width=72)
    stopped = np.flatnonzero((src.path.speeds[:-1] == 0) & (src.path.speeds[1:] == 0))
    assert stopped.size > 0, "the path has no stop"
    i = int(stopped[0])
    np.testing.assert_array_equal(src.poses[i], src.poses[i + 1])
    np.testing.assert_array_equal(src.image(i), src.image(i + 1))
    moving = int(np.flatnonzero(src.path.speeds > 5)[0])
    assert not np.array_equal(src.image(moving), src.image(moving + 1))


def test_paths_drive_like_a_car() -> None:
    for seed in range(4):
        path = DrivingPath(seed, 1200)
        speeds = path.speeds
        assert speeds.min() >= 0 and speeds.max() <= 15.0 + 1e-9
        assert 5.0 < speeds.mean() < 12.0
        assert (speeds == 0).any(), f"seed {seed}: no stop"
        accel = np.diff(speeds) * 10.0
        assert np.abs(accel).max() < 4.0  # m/s^2, smooth
        R = path.poses[:, :3, :3]
        forward = R[:, :, 2]
        assert np.degrees(np.abs(np.arctan2(forward[:, 0], forward[:, 2]))).max() <= 45.5
        pitch = np.degrees(np.arcsin(-forward[:, 1]))
        roll = np.degrees(np.arctan2(R[:, 1, 0], R[:, 1, 1]))
        assert np.abs(pitch).max() < 3.0 and np.abs(roll).max() < 3.0
        assert np.abs(pitch).max() > 0.05 and np.abs(roll).max() > 0.05
        # The camera rides 1.65 m above the ground plane y = 1.65 (y down), within the small bob.
        height = CAMERA_HEIGHT - path.poses[:, 1, 3]
        assert np.abs(height - 1.65).max() < 0.1
        np.testing.assert_allclose(np.diff(path.times), 0.1)


def test_split_is_fixed_disjoint_and_long_enough_for_the_kitti_metric() -> None:
    split = synthetic_split()
    assert split == synthetic_split()
    train, test = {s.seed for s in split.train}, {s.seed for s in split.test}
    assert len(train) >= 5 and len(test) >= 2 and not train & test
    for seq in split.test:
        assert DrivingPath(seq.seed, seq.length).length > 900.0


def test_scene_is_generated_lazily_with_bounded_memory() -> None:
    path = DrivingPath(2, 20000)  # about 160 km of road
    scene = StreetScene(path, seed=2)
    first = scene.cell(10).copy()
    for c in range(0, 3000, 3):
        scene.cell(c)
    assert len(scene._cells) <= 256
    np.testing.assert_array_equal(scene.cell(10), first)  # regenerated identically from the hash


def test_no_box_stands_on_the_road() -> None:
    path = DrivingPath(5, 1500)
    scene = StreetScene(path, seed=5)
    s = np.arange(-100.0, path.length + 300.0, 0.5)
    pts, _ = path.centre_line(s)
    for c in range(int(-50 // CELL_LENGTH), int((path.length + 250) // CELL_LENGTH), 7):
        for box in scene.cell(c):
            rel = pts - box[[C["cx"], C["cz"]]]
            e1 = box[[C["ex"], C["ez"]]]
            l1 = np.abs(rel @ e1) - box[C["h1"]]
            l2 = np.abs(rel @ np.array([-e1[1], e1[0]])) - box[C["h2"]]
            assert np.hypot(np.maximum(l1, 0), np.maximum(l2, 0)).min() >= 1.2 - 1e-9


def test_pickles_and_renders_the_same() -> None:
    src = SyntheticSource(seed=2, length=20, height=24, width=72)
    clone = pickle.loads(pickle.dumps(src))
    assert len(pickle.dumps(src)) < 2000
    np.testing.assert_array_equal(clone.image(5), src.image(5))


def test_bad_arguments() -> None:
    with pytest.raises(ValueError, match="seed"):
        SyntheticSource(seed=-1)
    with pytest.raises(ValueError, match="length"):
        SyntheticSource(length=0)
    with pytest.raises(ValueError, match="height, width"):
        SyntheticSource(height=4, width=100)
    src = SyntheticSource(seed=0, length=10, height=16, width=16)
    with pytest.raises(IndexError, match="out of range"):
        src.depth(10)


def test_depth_is_exact_at_sizes_that_are_not_whole_tiles() -> None:
    # The caster works on 8x8 tiles; the last tile row and column are partly outside the image.
    src = SyntheticSource(seed=6, length=60, height=21, width=67)
    depth = src.depth(40)
    assert depth.shape == (21, 67)
    np.testing.assert_allclose(depth, _ray_cast_reference(src, 40), rtol=2e-5)


def test_a_street_without_boxes_shows_only_ground_and_backdrop(monkeypatch: pytest.MonkeyPatch) -> None:
    src = SyntheticSource(seed=1, length=30, height=32, width=104)
    monkeypatch.setattr(src.scene, "boxes", lambda s_from, s_to: np.zeros((0, len(BOX_COLUMNS))))
    depth = src.depth(10)
    np.testing.assert_allclose(depth, _ray_cast_reference(src, 10), rtol=2e-5)
    assert depth[0].min() > 10.0 * depth[-1].max()  # backdrop above, the road just ahead below
    assert src.image(10).std() > 5.0  # still textured


def _lookup_points() -> tuple[np.ndarray, np.ndarray]:
    """Texel coordinates: random, in the last texel (which blends with the first), exactly on texels."""
    rng = np.random.default_rng(0)
    x = rng.uniform(0.0, 512.0, 4096).astype(np.float32)
    y = rng.uniform(0.0, 512.0, 4096).astype(np.float32)
    x[:64], y[64:128] = np.linspace(511.0, 511.999, 64, dtype=np.float32), np.float32(511.5)
    x[128:192], y[128:192] = np.float32(0.0), np.arange(64, dtype=np.float32)
    return x, y


def test_texture_lookups_are_bilinear_and_wrap_around() -> None:
    tile = noise_tiles(0)[1]
    x, y = _lookup_points()
    ours = np.empty((x.size, 4), np.float32)
    sample_wrapped(tile, x, y, ours)
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    wx, wy = (x - x0)[:, None].astype(np.float64), (y - y0)[:, None].astype(np.float64)
    x1, y1 = (x0 + 1) % 512, (y0 + 1) % 512
    t = tile.astype(np.float64)
    reference = (1 - wy) * ((1 - wx) * t[y0, x0] + wx * t[y0, x1]) + wy * ((1 - wx) * t[y1, x0] + wx * t[y1, x1])
    np.testing.assert_allclose(ours, reference, rtol=0, atol=2e-6)
    np.testing.assert_array_equal(ours[128:192], tile[np.arange(64), 0])


def test_texture_lookups_match_opencv_remap() -> None:
    if int(cv2.__version__.split(".")[0]) < 5:
        pytest.skip("OpenCV 4 rounds remap's bilinear weights to 1/32 texel; the renderer follows OpenCV 5")
    tile = noise_tiles(0)[1]
    x, y = _lookup_points()
    ours = np.empty((x.size, 4), np.float32)
    sample_wrapped(tile, x, y, ours)
    theirs = cv2.remap(
        tile, x.reshape(64, 64), y.reshape(64, 64), cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP
    ).reshape(-1, 4)
    np.testing.assert_allclose(ours, theirs, rtol=0, atol=1e-6)
