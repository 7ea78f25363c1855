"""The TensorBoard logger of build_trainer: the loss scalars and stage 1's four images in its event
file, the auto-mask image as the loss defines it, and training unchanged by the image log."""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
from torch.utils.data import DataLoader

from envs.snippets import SnippetDataset
from envs.sources.synthetic import SyntheticSource
from ltmvo.config import experiment_preset
from ltmvo.losses.objectives import synthesise
from ltmvo.losses.photometric import identity_errors, min_reprojection
from ltmvo.nn.vo_model import VOModel
from ltmvo.training.image_log import IMAGE_NAMES, ImageLog, SnippetSystem, view_images
from ltmvo.training.stage1 import Stage1System
from ltmvo.training.stage2 import Stage2System
from ltmvo.training.trainer import HPARAMS_METRICS, LOG_IMAGES_EVERY, build_trainer
from recipes.experiment.cli import TrainerOptions, parse_recipe_args, recipe_parser


def _config():
    """The smoke preset with 3-frame snippets, one per batch: the cheapest stage-1 step."""
    config = experiment_preset("baseline", "smoke")
    return replace(config, data=replace(config.data, snippet_length=3, batch_size=1))


def _fit(out_dir, logger, steps: int = 2) -> VOModel:
    config = _config()
    torch.manual_seed(config.optim.seed)
    model = VOModel.from_config(config.model)
    source = SyntheticSource(seed=1, length=5, height=64, width=64)
    loader = DataLoader(SnippetDataset([source], 3, step=1), batch_size=1, shuffle=False)
    trainer = build_trainer(config, out_dir, max_steps=steps, quiet=True, logger=logger, log_images_every=1)
    trainer.fit(Stage1System(model, config), train_dataloaders=loader)
    return model


def test_tensorboard_event_file_holds_the_four_images_and_the_loss_scalars(tmp_path):
    model = _fit(tmp_path / "tb", "tensorboard")
    (events,) = (tmp_path / "tb" / "tensorboard").glob("version_*/events.out.tfevents.*")
    board = EventAccumulator(str(events.parent), size_guidance={"images": 0, "scalars": 0})
    board.Reload()
    tags = board.Tags()
    assert set(tags["images"]) == {f"images/{name}" for name in IMAGE_NAMES}
    for name in IMAGE_NAMES:
        logged = board.Images(f"images/{name}")
        assert [image.step for image in logged] == [0, 1]  # every step, as asked
        assert (logged[0].width, logged[0].height) == (64, 64)
    assert {"train/appearance", "train/smoothness", "train/total"} <= set(tags["scalars"])
    assert len(board.Scalars("train/total")) == 2
    # the CSV log is still written beside it (what a resume continues and losses.png plots)
    assert list((tmp_path / "tb" / "logs").glob("version_*/metrics.csv"))
    # the image log reruns the model in eval mode without gradients: training is unchanged
    plain = _fit(tmp_path / "csv", "csv")
    for (name, a), b in zip(model.state_dict().items(), plain.state_dict().values()):
        assert torch.equal(a, b), name


def _textured(height: int, width: int) -> torch.Tensor:
    """A smooth random texture ``[1, 3, H, W]`` in [0, 1] (SSIM needs structure to tell shifts apart)."""
    generator = torch.Generator().manual_seed(0)
    coarse = torch.rand(1, 3, height // 4, width // 4, generator=generator)
    return torch.nn.functional.interpolate(coarse, size=(height, width), mode="bicubic").clamp(0, 1)


def test_the_automask_image_is_the_losss_own_mask():
    """A camera moving 4 px right per frame over a textured wall at depth 1, and a block that moves
    with the camera (the same pixels in every frame): the loss masks that block out, and nothing else."""
    height, width, shift = 48, 64, 4
    wall = _textured(height, width + 2 * shift)
    target = wall[..., shift : shift + width].clone()
    previous = wall[..., :width].clone()  # the wall shifted 4 px right in the image
    block = (slice(None), slice(None), slice(16, 32), slice(24, 40))
    previous[block] = target[block]  # the object riding with the camera
    K = torch.tensor([[[40.0, 0.0, 31.5], [0.0, 40.0, 23.5], [0.0, 0.0, 1.0]]])
    # T_{t->t-1}: a target point x lands at x + shift * Z / fx in the previous camera, at Z = 1
    T = torch.eye(4)[None]
    T[0, 0, 3] = shift / 40.0
    loss = replace(experiment_preset("baseline", "smoke").loss, min_depth=0.5, max_depth=2.0, automask=True)
    disp = torch.full((1, 1, height, width), (1 / 1.0 - 1 / loss.max_depth) / (1 / loss.min_depth - 1 / loss.max_depth))

    images = view_images(target, [previous], [T], disp, K, loss, generator=torch.Generator().manual_seed(3))

    warped = synthesise(previous, disp, T, K, loss)  # the loss's own warp
    identity = identity_errors(target, [previous], loss.alpha, loss.norm, generator=torch.Generator().manual_seed(3))
    _, mask = min_reprojection(target, [warped], identity, loss.alpha, loss.norm)
    assert torch.equal(images["automask"], mask[0].float())
    inner = images["automask"][0, 6:-6, 6:-6]  # away from the border the warp cannot fill
    assert inner[16 - 6 + 3 : 32 - 6 - 3, 24 - 6 + 3 : 40 - 6 - 3].max() == 0  # the riding block is masked out
    outside = torch.ones_like(inner, dtype=torch.bool)
    outside[16 - 6 - 3 : 32 - 6 + 3, 24 - 6 - 3 : 40 - 6 + 3] = False
    assert inner[outside].mean() > 0.95  # the wall is kept
    # the synthesised frame is the warp, which recovers the target on the wall
    assert (images["synthesised"] - target[0]).abs()[:, 6:-6, 6:10].max() < 1e-4
    assert images["disparity"].shape == (1, height, width) and images["disparity"].max() == 1

    off = view_images(target, [previous], [T], disp, K, replace(loss, automask=False))
    assert off["automask"].min() == 1  # without auto-masking the loss keeps every pixel


def test_options_are_checked_before_anything_is_written_and_the_recipes_default_is_the_trainers(tmp_path):
    with pytest.raises(ValueError, match="every"):
        ImageLog(0)
    with pytest.raises(ValueError, match="logger: expected one of csv, tensorboard"):
        build_trainer(_config(), tmp_path / "run", quiet=True, logger="wandb")
    with pytest.raises(ValueError, match="log_images_every"):
        build_trainer(_config(), tmp_path / "run", quiet=True, logger="tensorboard", log_images_every=-1)
    assert not (tmp_path / "run").exists()
    assert TrainerOptions().log_images_every == LOG_IMAGES_EVERY
    assert TrainerOptions().logger == "csv"


def test_the_image_log_watches_stage_1_systems_only():
    config = experiment_preset("two_stage", "smoke")
    model = VOModel.from_config(config.model)
    assert isinstance(Stage1System(model, config), SnippetSystem)
    assert not isinstance(Stage2System(model, config), SnippetSystem)


def test_the_recipes_take_logger_and_log_images_every(tmp_path, capsys):
    parser = recipe_parser("t")
    argv = ["--preset", "smoke", "--out", str(tmp_path / "D"), "--logger", "tensorboard", "--log-images-every", "5"]
    args, _ = parse_recipe_args(parser, "baseline", argv)
    assert args.trainer.as_kwargs()["logger"] == "tensorboard" and args.trainer.log_images_every == 5
    args, _ = parse_recipe_args(recipe_parser("t"), "baseline", ["--preset", "smoke", "--out", str(tmp_path / "D")])
    assert (args.trainer.logger, args.trainer.log_images_every) == ("csv", LOG_IMAGES_EVERY)
    for bad, option in ((["--logger", "wandb"], "--logger"), (["--log-images-every", "-1"], "--log-images-every")):
        with pytest.raises(SystemExit) as stopped:
            parse_recipe_args(recipe_parser("t"), "baseline", ["--preset", "smoke", *bad])
        assert stopped.value.code == 2 and option in capsys.readouterr().err


def test_a_two_stage_smoke_run_logs_images_in_stage_1_and_scalars_in_stage_2(smoke_two_stage):
    out = smoke_two_stage.out  # --logger tensorboard --log-images-every 2
    boards = {}
    for stage in ("stage1", "stage2"):
        (folder,) = (out / stage / "tensorboard").glob("version_*")
        boards[stage] = EventAccumulator(str(folder), size_guidance={"images": 0, "scalars": 0})
        boards[stage].Reload()
    stage1, stage2 = (boards[stage].Tags() for stage in ("stage1", "stage2"))
    trajectory = "val/trajectory/synthetic-009"  # the streaming validation's aligned trajectory
    assert set(stage1["images"]) == {f"images/{name}" for name in IMAGE_NAMES} | {trajectory}
    assert [image.step for image in boards["stage1"].Images("images/target")] == [0, 2, 4]  # smoke: 6 steps
    assert "train/total" in stage1["scalars"] and "val/ate_m" in stage1["scalars"]
    assert "train/long" in stage2["scalars"]  # L_long, stage 2's objective
    # stage 2 streams the validation sequence too: its scores and its trajectory
    assert {"val/ate_m", "val/t_rel_percent", "val/ate_m/synthetic-009"} <= set(stage2["scalars"])
    assert stage2["images"] == [trajectory]
    image = boards["stage2"].Images(trajectory)[-1]
    assert (image.width, image.height) == (400, 400)
    for stage, board in boards.items():
        # the learning rate of every step, and the configuration in the HPARAMS tab against the scores
        rates = board.Scalars("lr-Adam")
        assert rates and rates[0].value == pytest.approx(experiment_preset("two_stage", "smoke").optim.lr), stage
        hparams = _hparams(board)
        assert hparams["model.pose_net"] == "two_layer" and hparams["data.height"] == 64, stage
        assert _hparams_metrics(board) == set(HPARAMS_METRICS), stage


def _hparams(board: EventAccumulator) -> dict[str, object]:
    from tensorboard.plugins.hparams import plugin_data_pb2

    content = board.PluginTagToContent("hparams")["_hparams_/session_start_info"]
    info = plugin_data_pb2.HParamsPluginData.FromString(content).session_start_info
    return {
        key: value.WhichOneof("kind") and getattr(value, value.WhichOneof("kind"))
        for key, value in info.hparams.items()
    }


def _hparams_metrics(board: EventAccumulator) -> set[str]:
    from tensorboard.plugins.hparams import plugin_data_pb2

    content = board.PluginTagToContent("hparams")["_hparams_/experiment"]
    experiment = plugin_data_pb2.HParamsPluginData.FromString(content).experiment
    return {info.name.tag for info in experiment.metric_infos}
