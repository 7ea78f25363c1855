"""The recipes' data: ``--stride`` (``DataConfig.stride``) subsamples training and test frames alike."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import yaml

from envs.sources import FrameCache, Resized, Strided
from ltmvo.config import experiment_preset
from ltmvo.errors import LtmvoError
from recipes.experiment.cli import parse_recipe_args, recipe_parser
from recipes.experiment.data import SMOKE_SYNTHETIC, build_data
from recipes.experiment.run_folder import open_run


def test_stride_takes_every_nth_frame_of_train_and_test(tmp_path):
    args, _ = parse_recipe_args(recipe_parser("t"), "two_stage", ["--preset", "smoke", "--out", str(tmp_path)])
    data = experiment_preset("two_stage", "smoke").data
    whole = build_data(args, replace(data, stride=1))
    strided = build_data(args, replace(data, stride=3))
    (test_length,) = (n for _, n in SMOKE_SYNTHETIC["test"])
    assert [len(s) for s in strided.train] == [-(-n // 3) for _, n in SMOKE_SYNTHETIC["train"]]
    (test,) = strided.test
    assert len(test) == -(-test_length // 3) and test.name == f"{whole.test[0].name}-every3"
    np.testing.assert_array_equal(test.poses, whole.test[0].poses[::3])
    np.testing.assert_array_equal(test.image(2), whole.test[0].image(6))
    # the geometric baseline reads the native frames under the resize: the same strided frames
    assert isinstance(test, Resized) and isinstance(test.source, Strided) and len(test.source) == len(test)


def test_native_train_renders_resize_the_training_frames_as_the_test_frames(tmp_path):
    args, _ = parse_recipe_args(recipe_parser("t"), "two_stage", ["--preset", "smoke", "--out", str(tmp_path)])
    data = experiment_preset("two_stage", "smoke").data
    point_sampled = build_data(args, data).train
    resized = build_data(args, replace(data, native_train_renders=True)).train
    for cached in (*point_sampled, *resized):
        assert isinstance(cached, FrameCache) and cached.image_size == (data.height, data.width)
    # rendered at the working size, no resize; rendered as the test sequences are, then resized
    assert not any(isinstance(cached.source, Resized) for cached in point_sampled)
    assert all(isinstance(cached.source, Resized) for cached in resized)
    assert {cached.source.source.image_size for cached in resized} == {(192, 640)}
    assert resized[0].name == point_sampled[0].name
    np.testing.assert_array_equal(resized[0].poses, point_sampled[0].poses)
    # the same view, averaged down rather than point-sampled: close, not equal
    first, other = resized[0].image(0).astype(float), point_sampled[0].image(0).astype(float)
    assert np.corrcoef(first.ravel(), other.ravel())[0, 1] > 0.8 and not np.array_equal(first, other)


def test_the_stride_option_overrides_the_preset_and_is_recorded(tmp_path):
    args, _ = parse_recipe_args(recipe_parser("t"), "two_stage", ["--stride", "2", "--out", str(tmp_path / "a")])
    assert args.config.data.stride == 2
    run = open_run(args.out, args.config, resume=False, overwrite=False)
    run.release()
    assert yaml.safe_load((run.path / "config.yaml").read_text())["data"]["stride"] == 2
    args, _ = parse_recipe_args(recipe_parser("t"), "two_stage", ["--out", str(tmp_path / "b")])
    assert args.config.data.stride == experiment_preset("two_stage", "tiny").data.stride


@pytest.mark.parametrize("value", ["0", "-1", "two"])
def test_a_bad_stride_is_a_parser_error(value, capsys):
    with pytest.raises(SystemExit) as exit_:
        parse_recipe_args(recipe_parser("t"), "two_stage", ["--stride", value])
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert "--stride" in err and len(err.strip().splitlines()) == 1


def test_a_missing_sequence_is_an_exception_not_an_exit(shared_data, tmp_path):
    argv = ["--data", "kitti_odometry", "--root", str(shared_data / "kitti_odometry"), "--test", "07"]
    args, _ = parse_recipe_args(recipe_parser("t"), "two_stage", [*argv, "--camera", "0", "--out", str(tmp_path)])
    with pytest.raises(LtmvoError, match="07"):
        build_data(args, args.config.data)
    assert not any(tmp_path.iterdir())  # nothing written before the data is known


def test_the_default_resizes_training_and_test_frames_from_the_native_size(tmp_path):
    from recipes.experiment.data import SYNTHETIC_NATIVE

    args, _ = parse_recipe_args(
        recipe_parser("t"), "two_stage", ["--train", "3", "--test", "9", "--out", str(tmp_path)]
    )
    data = build_data(args, args.config.data)
    size = (args.config.data.height, args.config.data.width)
    (train,), (test,) = data.train, data.test
    assert isinstance(train, FrameCache)  # training reads its frames many times: each is rendered once
    assert isinstance(train.source, Resized) and train.image_size == size
    assert isinstance(train.source.source, Strided) and train.source.source.image_size == SYNTHETIC_NATIVE
    assert isinstance(test, Resized) and test.source.image_size == SYNTHETIC_NATIVE
    np.testing.assert_array_equal(train.image(0), train.source.image(0))
    # rendered at the working size instead, the training frames are the renderer's own
    point_sampled = build_data(args, replace(args.config.data, native_train_renders=False)).train[0]
    assert isinstance(point_sampled.source, Strided) and point_sampled.source.image_size == size
