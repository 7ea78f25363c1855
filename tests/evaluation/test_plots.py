"""Plots: PNGs of the requested size with visible content."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from ltmvo.evaluation.metrics import kitti_relative_errors
from ltmvo.evaluation.plots import plot_errors_per_length, plot_trajectories, trajectory_image
from ltmvo.evaluation.trajectory import chain


def loop(n: int, noise: float, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    T = np.tile(np.eye(4), (n - 1, 1, 1))
    T[:, :3, :3] = Rotation.from_rotvec(
        np.array([0.0, 2 * np.pi / n, 0.0]) + rng.normal(scale=noise, size=(n - 1, 3))
    ).as_matrix()
    T[:, 2, 3] = -1.0
    return chain(T)


def read_png(path):
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    assert image is not None, f"{path} is not a readable PNG"
    return image


def test_trajectory_plot_has_the_size_and_draws_every_line(tmp_path):
    gt = loop(200, 0.0, 0)
    estimates = {"method A": loop(200, 0.01, 1), "method B": loop(200, 0.02, 2)}
    path = plot_trajectories(tmp_path / "out" / "traj.png", gt, estimates, title="seq", size=(640, 480))
    assert path.stat().st_size > 0
    image = read_png(path)
    assert image.shape == (480, 640, 3)
    # Ground truth is black; matplotlib's first two colours (blue, orange) draw the estimates.
    b, g, r = (image[:, :, c].astype(int) for c in range(3))
    assert np.sum((b < 60) & (g < 60) & (r < 60)) > 300
    assert np.sum((b > 150) & (r < 80)) > 100  # tab:blue
    assert np.sum((r > 200) & (b < 80) & (g > 100)) > 100  # tab:orange
    assert list(tmp_path.joinpath("out").iterdir()) == [path]


def test_trajectory_plot_uses_the_requested_plane(tmp_path):
    # A path in the x-y plane only: its x-z view is a flat line, its x-y view is not.
    poses = np.tile(np.eye(4), (50, 1, 1))
    angle = np.linspace(0, np.pi, 50)
    poses[:, 0, 3], poses[:, 1, 3] = 10 * np.cos(angle), 10 * np.sin(angle)

    def drawn_rows(plane):
        image = read_png(
            plot_trajectories(tmp_path / f"{plane}.png", None, {"est": poses}, plane=plane, size=(400, 400))
        )
        blue = (image[:, :, 0] > 150) & (image[:, :, 2] < 80)
        return np.unique(np.nonzero(blue)[0]).size

    assert drawn_rows("xy") > 3 * drawn_rows("xz")
    with pytest.raises(ValueError, match="plane"):
        plot_trajectories(tmp_path / "bad.png", None, {"est": poses}, plane="zz")


def test_error_plot(tmp_path):
    gt = loop(300, 0.0, 0)
    results = {
        "A": kitti_relative_errors(gt, loop(300, 0.002, 1), lengths=(10, 20, 50, 400)),
        "B": kitti_relative_errors(gt, loop(300, 0.004, 2), lengths=(10, 20, 50, 400)),
    }
    assert results["A"].per_length[400].num_segments == 0  # drawn without that length
    image = read_png(plot_errors_per_length(tmp_path / "err.png", results, size=(900, 400)))
    assert image.shape == (400, 900, 3)
    assert np.sum((image[:, :, 0] > 150) & (image[:, :, 2] < 80)) > 100
    with pytest.raises(ValueError, match="results"):
        plot_errors_per_length(tmp_path / "none.png", {})
    with pytest.raises(TypeError, match="KittiErrors"):
        plot_errors_per_length(tmp_path / "bad.png", {"A": 1.0})


def test_trajectory_image_is_the_plots_pixels_as_an_array(tmp_path):
    gt, est = loop(60, 0.0, 0), loop(60, 0.02, 1)
    image = trajectory_image(gt, {"estimate": est}, size=(300, 200))
    assert image.shape == (200, 300, 3) and image.dtype == np.uint8
    written = read_png(plot_trajectories(tmp_path / "t.png", gt, {"estimate": est}, size=(300, 200)))
    assert np.abs(written[..., ::-1].astype(int) - image).max() <= 1  # the same figure (cv2 reads BGR)
