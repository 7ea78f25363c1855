"""The recipes' command line: the configuration's layers, --print-config, and one-line errors."""

from __future__ import annotations

import os
import resource
import subprocess
import sys
from dataclasses import replace

import pytest
import yaml

from ltmvo.config import experiment_preset, load_config, save_config
from recipes.experiment.cli import parse_recipe_args, recipe_parser
from tests.helpers import ROOT


def parse(*argv: str, recipe: str = "two_stage"):
    args, _ = parse_recipe_args(recipe_parser("t"), recipe, list(argv))
    return args


def parse_error(capsys, *argv: str, recipe: str = "two_stage") -> str:
    with pytest.raises(SystemExit) as exit_:
        parse(*argv, recipe=recipe)
    assert exit_.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err  # one line, no usage block, no traceback
    return err


def test_dotted_overrides_follow_the_field_paths(tmp_path):
    args = parse(
        "--data.batch_size", "4", "--optim.lr", "1e-3", "--model.first_layer_skip", "false", "--out", str(tmp_path)
    )
    preset = experiment_preset("two_stage", "tiny")
    assert args.config.data.batch_size == 4 and args.config.optim.lr == 1e-3
    assert preset.model.first_layer_skip and not args.config.model.first_layer_skip
    assert args.config.loss == preset.loss and args.config.stage2 == preset.stage2  # nothing else changes
    assert args.overrides == {"data": {"batch_size": 4}, "optim": {"lr": 1e-3}, "model": {"first_layer_skip": False}}


def test_precedence_is_preset_then_config_file_then_dotted_then_convenience_flags(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump({"optim": {"seed": 5, "lr": 2e-3}, "data": {"stride": 2, "batch_size": 3}}))
    args = parse("--optim.seed", "6", "--config", str(path), "--data.stride", "4")  # order does not matter
    assert args.config.optim.lr == 2e-3 and args.config.data.batch_size == 3  # the file over the preset
    assert args.config.optim.seed == 6 and args.config.data.stride == 4  # dotted over the file
    args = parse("--config", str(path), "--optim.seed", "6", "--seed", "7", "--stride", "1", "--data.stride", "4")
    assert args.config.optim.seed == 7 and args.config.data.stride == 1  # convenience flags last
    assert parse("--config", str(path)).config.optim.seed == 5
    assert parse().config == experiment_preset("two_stage", "tiny")


def test_a_runs_config_yaml_round_trips_through_config_and_print_config(tmp_path, capsys):
    config = parse("--preset", "smoke", "--optim.lr", "0.02", "--loss.norm", "l1").config
    save_config(tmp_path / "config.yaml", config)
    assert parse("--preset", "smoke", "--config", str(tmp_path / "config.yaml")).config == config
    with pytest.raises(SystemExit) as exit_:
        parse("--preset", "smoke", "--config", str(tmp_path / "config.yaml"), "--print-config")
    assert exit_.value.code == 0
    printed = capsys.readouterr().out
    (tmp_path / "printed.yaml").write_text(printed)
    assert parse("--config", str(tmp_path / "printed.yaml")).config == config
    assert printed.startswith((tmp_path / "config.yaml").read_text())  # the configuration, then run:
    assert load_config(tmp_path / "config.yaml") == config


def _printed(capsys, *argv: str, recipe: str = "two_stage") -> str:
    with pytest.raises(SystemExit) as exit_:
        parse(*argv, "--print-config", recipe=recipe)
    assert exit_.value.code == 0
    return capsys.readouterr().out


def test_print_config_includes_the_run_flags_and_its_output_gives_the_same_run(tmp_path, capsys):
    argv = [
        "--preset", "smoke", "--logger", "tensorboard", "--out", str(tmp_path / "run"), "--test", "9",
        "--accelerator", "cpu", "--depth", "--log-images-every", "7", "--optim.lr", "0.02", "--seed", "3",
    ]  # fmt: skip
    printed = _printed(capsys, *argv)
    run = yaml.safe_load(printed)["run"]
    assert (run["preset"], run["logger"], run["out"]) == ("smoke", "tensorboard", str(tmp_path / "run"))
    assert (run["test"], run["accelerator"], run["depth"], run["log_images_every"]) == ("9", "cpu", True, 7)
    (tmp_path / "printed.yaml").write_text(printed)
    again, first = parse("--config", str(tmp_path / "printed.yaml")), parse(*argv)
    assert replace(again, overrides={}) == replace(first, overrides={})  # every option, the config's too
    assert again.variant_config("one_layer") == first.variant_config("one_layer")  # what ablations train
    # a flag on the command line wins over the file's run: value
    again = parse("--config", str(tmp_path / "printed.yaml"), "--logger", "csv")
    assert again.trainer.logger == "csv" and again.preset == "smoke" and again.config.optim.lr == 0.02


def test_print_config_records_a_recipes_own_flags(tmp_path, capsys):
    def parser():
        built = recipe_parser("t")
        built.add_argument("--seeds", type=int, nargs="+", default=[0], help="seeds")
        return built

    with pytest.raises(SystemExit):
        parse_recipe_args(parser(), "ablations", ["--preset", "smoke", "--seeds", "0", "1", "--print-config"])
    printed = capsys.readouterr().out
    assert yaml.safe_load(printed)["run"]["seeds"] == [0, 1]
    (tmp_path / "printed.yaml").write_text(printed)
    assert parse_recipe_args(parser(), "ablations", ["--config", str(tmp_path / "printed.yaml")])[1].seeds == [0, 1]


def test_a_config_files_unknown_run_flag_is_named(tmp_path, capsys):
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump({"run": {"prest": "smoke"}}))
    assert "run.prest: not a flag of this recipe" in parse_error(capsys, "--config", str(path))


def test_the_pose_init_flag_is_recorded_absolute_over_the_dotted_field(tmp_path, monkeypatch):
    (tmp_path / "penc.pt").write_bytes(b"x")
    monkeypatch.chdir(tmp_path)
    args = parse("--model.pose_init", "elsewhere.pt", "--pose-init", "penc.pt")
    assert args.config.model.pose_init == str(tmp_path / "penc.pt")


def test_the_config_records_the_real_source_and_root(shared_data):
    root = shared_data / "kitti_odometry"
    args = parse("--data", "kitti_odometry", "--root", str(root), "--test", "06")
    assert (args.config.data.source, args.config.data.root) == ("kitti_odometry", str(root.resolve()))
    assert (args.data, args.root) == ("kitti_odometry", root.resolve())


@pytest.mark.parametrize(
    ("argv", "named"),
    [
        (["--test", "5-3"], "--test: the range 5-3 is empty"),
        (["--train", "0,0"], "--train: sequence 0 is listed twice"),
        (["--train", "abc"], "--train: 'abc' is not a sequence number"),
        (["--camera", "7"], "--camera"),
        (["--fov-deg", "-5"], "--fov-deg"),
        (["--fov-deg", "inf"], "--fov-deg"),
        (["--max-diff", "inf"], "--max-diff: expected"),
        (["--max-diff", "-1"], "--max-diff: expected a positive number of seconds"),
        (["--max-diff", "0"], "--max-diff"),
        (["--devices", "two"], "--devices"),
        (["--devices", "0"], "--devices"),
        (["--accelerator", "quantum"], "--accelerator: expected one of auto, cpu, gpu"),
        (["--data", "kitty"], "--data.source: expected one of synthetic, kitti_odometry, kitti_raw, tum, video"),
        (["--data", "tum"], "--data tum needs --root"),
        (["--loss.norm", "l3"], "--loss.norm: expected one of l1, l2"),
        (["--data.batch_size", "x"], "--data.batch_size: expected int"),
        (["--optim.lr", "-1"], "--optim.lr: expected > 0"),
        (["--stride", "0"], "--stride: expected a positive integer"),
        (["--resume", "--overwrite"], "--resume and --overwrite"),
        (["--init", "missing.pt"], "--init: missing.pt is not a file"),
        (["--depth-init", "missing.pth"], "--depth-init: missing.pth is not a file"),
        (["--preset", "huge"], "--preset"),
        (["--epochz", "3"], "unrecognized arguments: --epochz"),
    ],
)
def test_each_bad_value_is_one_line_naming_the_option(argv, named, capsys):
    assert named in parse_error(capsys, *argv)


def test_a_bad_config_file_names_the_file_and_line_or_key(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("optim:\n  lr: [1\n")
    assert f"{bad}, line" in parse_error(capsys, "--config", str(bad))
    bad.write_text("data:\n  source: kitty\n")
    err = parse_error(capsys, "--config", str(bad))
    assert str(bad) in err and "data.source: expected one of ['synthetic'" in err
    bad.write_bytes(b"\xff\xfe\x00")
    assert "not a UTF-8 text file" in parse_error(capsys, "--config", str(bad))


def test_an_out_that_is_a_file_or_cannot_be_created_is_refused(tmp_path, capsys):
    (tmp_path / "file").write_text("")
    assert "--out: " in parse_error(capsys, "--out", str(tmp_path / "file"))
    assert "file is not a folder" in parse_error(capsys, "--out", str(tmp_path / "file" / "run"))
    if os.geteuid() != 0:  # root writes anywhere
        locked = tmp_path / "locked"
        locked.mkdir(mode=0o500)
        assert "Permission denied" in parse_error(capsys, "--out", str(locked / "run"))


def test_an_out_under_proc_or_with_an_overlong_name_is_one_line_naming_out(tmp_path, capsys):
    err = parse_error(capsys, "--out", "/proc/ltmvo_pred")
    assert "--out: cannot write /proc/ltmvo_pred: cannot write in /proc" in err
    assert "is longer than the file system allows" in parse_error(capsys, "--out", str(tmp_path / ("r" * 300)))
    assert list(tmp_path.iterdir()) == []


def test_a_value_that_starts_with_a_minus_sign_names_the_flag_and_the_equals_form(capsys):
    from recipes import predict

    with pytest.raises(SystemExit) as exit_:
        predict.main(["--data", "video", "--root", "clip.mp4", "--K", "-718.9,718.9,607.2,185.2"])
    assert exit_.value.code == 2
    err = capsys.readouterr().err.strip()
    assert "--K: the value -718.9,718.9,607.2,185.2 starts with '-'" in err
    assert "write it as --K=-718.9,718.9,607.2,185.2" in err and len(err.splitlines()) == 1


def test_asking_for_a_gpu_without_one_is_a_parser_error(capsys):
    import torch

    if torch.cuda.is_available():
        pytest.skip("this machine has CUDA")
    for name in ("gpu", "cuda"):
        assert f"--accelerator {name}: CUDA is not available" in parse_error(capsys, "--accelerator", name)
    assert parse().trainer.accelerator == "auto"


def _run(*argv: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    return subprocess.run([sys.executable, *argv], cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize("form", ["script", "module"])
def test_help_is_quick_imports_no_torch_and_prints_each_default_once(form):
    target = ["recipes/two_stage.py"] if form == "script" else ["-m", "recipes.two_stage"]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    assert _run(*target, "--help").returncode == 0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    # CPU seconds, not wall time: the machine may be shared, the work is what --help costs
    assert (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime) < 2.0
    proc = _run("-X", "importtime", *target, "--help")
    assert proc.returncode == 0, proc.stderr[-2000:]
    imported = {line.split("|")[-1].strip() for line in proc.stderr.splitlines() if "|" in line}
    assert "jsonargparse" in imported  # the bookkeeping is there, and lists no torch, no Lightning
    assert not {m for m in imported if m == "torch" or m.startswith(("torch.", "pytorch_lightning", "lightning"))}
    help_text = " ".join(proc.stdout.split())
    for option in ("--data.batch_size", "--optim.lr", "--model.first_layer_skip", "--config", "--print-config"):
        assert option in help_text
    entries = [e for e in proc.stdout.split("\n  --")[1:]]
    assert len(entries) > 60
    for entry in entries:
        assert entry.count("default:") <= 1, entry


def test_every_recipe_has_a_main_behind_the_guard():
    for path in sorted((ROOT / "recipes").glob("*.py")):
        if path.name in ("__init__.py", "console.py"):  # console.py: the installed commands, no recipe
            continue
        text = path.read_text()
        assert "def main(" in text and 'if __name__ == "__main__":\n    run_main(main)' in text, path.name


def test_other_variants_take_the_command_lines_changes_and_keep_their_names(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump({"name": "mine", "loss": {"alpha": 0.5}}))
    args = parse("--config", str(path), "--optim.epochs", "3", "--seed", "2", recipe="ablations")
    assert args.config.name == "mine"
    no_memory = args.variant_config("no_memory")
    assert no_memory.name == "no_memory-tiny" and not no_memory.model.use_memory
    assert (no_memory.loss.alpha, no_memory.optim.epochs, no_memory.optim.seed) == (0.5, 3, 2)


def test_every_config_field_has_help_from_its_docstring():
    import dataclasses

    from ltmvo.config import DataConfig, LossConfig, ModelConfig, OptimConfig, Stage2Config
    from recipes.experiment.cli import _attribute_docs

    for cls in (ModelConfig, DataConfig, LossConfig, OptimConfig, Stage2Config):
        docs = _attribute_docs(cls)
        for f in dataclasses.fields(cls):
            assert len(docs.get(f.name, "")) > 10, (cls.__name__, f.name)
