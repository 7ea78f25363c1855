"""ExperimentConfig: presets per variant and size, YAML/JSON round trips, validation messages."""

from __future__ import annotations

import dataclasses
import json

import pytest
import yaml
from hypothesis import given
from hypothesis import strategies as st

from ltmvo.config import (
    SIZE_PRESETS,
    VARIANTS,
    ConfigError,
    ConfigWarning,
    DataConfig,
    ExperimentConfig,
    LossConfig,
    ModelConfig,
    OptimConfig,
    Stage2Config,
    config_from_dict,
    experiment_preset,
    load_config,
    merge_config_dicts,
    save_config,
)


def _flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for key, value in d.items():
        if isinstance(value, dict):
            out.update(_flatten(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


ALL_PRESETS = [(v, s) for v in VARIANTS for s in sorted(SIZE_PRESETS)]


@pytest.mark.parametrize(("variant", "size"), ALL_PRESETS)
@pytest.mark.parametrize("suffix", [".yaml", ".json"])
def test_every_preset_round_trips_through_files(tmp_path, variant, size, suffix):
    config = experiment_preset(variant, size)
    path = save_config(tmp_path / f"run{suffix}", config)
    assert load_config(path) == config
    assert config_from_dict(config.to_dict()) == config
    text = path.read_text()
    data = yaml.safe_load(text) if suffix == ".yaml" else json.loads(text)
    assert data == config.to_dict()  # the file is the plain nested dict, nothing language-specific
    assert not list(tmp_path.glob(".*tmp"))  # written atomically, no temporary left behind


def test_paper_preset_is_the_papers_setting():
    cfg = experiment_preset("two_stage", "paper")
    assert (cfg.data.height, cfg.data.width, cfg.model.channel_scale) == (192, 640, 1.0)
    assert (cfg.data.snippet_length, cfg.stage2.snippets, cfg.stage2_length) == (7, 16, 97)
    assert cfg.data.batch_size == 2 and cfg.data.augment
    assert (cfg.loss.alpha, cfg.loss.norm, cfg.loss.smoothness_weight, cfg.loss.cycle_weight) == (
        0.85,
        "l2",
        1e-3,
        1e-3,
    )
    assert cfg.loss.scales == 4 and cfg.loss.automask
    opt = cfg.optim
    assert (opt.lr, opt.lr_drop_epoch, opt.epochs) == (5e-5, 15, 20)
    assert opt.lr * opt.lr_drop_factor == pytest.approx(5e-6)
    assert cfg.stage2.enabled and cfg.stage2.snippets == 16 and cfg.stage2.epochs == 20
    assert cfg.model.memory_capacity == cfg.data.snippet_length
    assert ExperimentConfig() == cfg  # the defaults are the paper's full method


@pytest.mark.parametrize("size", sorted(SIZE_PRESETS))
def test_sizes_set_image_and_width_from_the_size_preset(size):
    sizes = SIZE_PRESETS[size]
    for variant in VARIANTS:
        cfg = experiment_preset(variant, size)
        assert (cfg.data.height, cfg.data.width, cfg.model.channel_scale) == (
            sizes.height,
            sizes.width,
            sizes.channel_scale,
        )
        assert cfg.name == f"{variant}-{size}"
        # the tiny size renders its training sequences as the test sequences are, then resizes them
        assert cfg.data.native_train_renders == (size == "tiny")


@pytest.mark.parametrize("variant", ["baseline", "one_layer"])
def test_variants_without_a_second_layer_have_no_second_layer_terms_or_stage2(variant):
    cfg = experiment_preset(variant, "tiny")
    assert cfg.model.pose_net == variant
    assert not cfg.loss.use_abs_appearance and not cfg.loss.use_cycle
    assert not cfg.stage2.enabled


def test_two_layer_is_two_stage_without_stage2():
    diff = _differences(experiment_preset("two_layer", "tiny"), experiment_preset("two_stage", "tiny"))
    assert diff == {"stage2.enabled": (False, True)}


def _differences(a: ExperimentConfig, b: ExperimentConfig) -> dict:
    fa, fb = _flatten(a.to_dict()), _flatten(b.to_dict())
    return {k: (fa[k], fb[k]) for k in fa if fa[k] != fb[k] and k != "name"}


@pytest.mark.parametrize(
    ("variant", "expected"),
    [
        ("no_cycle", {"loss.use_cycle": False}),
        ("no_pose_features", {"model.use_pose_features": False}),
        ("no_depth_features", {"model.use_depth_features": False}),
        ("no_memory", {"model.use_memory": False}),
        ("stage2_49", {"stage2.snippets": 8}),
        ("stage2_73", {"stage2.snippets": 12}),
        ("l1", {"loss.norm": "l1"}),
    ],
)
def test_each_ablation_is_two_stage_with_one_change(variant, expected):
    # "tiny": its two_stage has M = 16, so stage2_97 is the one variant equal to it
    diff = _differences(experiment_preset(variant, "tiny"), experiment_preset("two_stage", "tiny"))
    assert {k: v[0] for k, v in diff.items()} == expected


@pytest.mark.parametrize(("variant", "frames"), [("stage2_49", 49), ("stage2_73", 73), ("stage2_97", 97)])
@pytest.mark.parametrize("size", sorted(SIZE_PRESETS))
def test_stage2_sequence_lengths(variant, frames, size):
    assert experiment_preset(variant, size).stage2_length == frames


def test_cpu_sizes_train_shorter_with_a_higher_rate():
    paper = experiment_preset("two_stage", "paper").optim
    assert paper.steps_per_epoch is None  # the paper's epoch is the whole training split
    for size in ("tiny", "smoke"):
        opt = experiment_preset("two_stage", size).optim
        # a few thousand steps in all, where one of the paper's epochs over KITTI is about 20000
        assert opt.steps_per_epoch is not None and opt.epochs * opt.steps_per_epoch <= 3600
        assert opt.lr > paper.lr


def test_unknown_variant_and_size():
    with pytest.raises(ConfigError, match="variant.*three_stage"):
        experiment_preset("three_stage")
    with pytest.raises(ConfigError, match="size preset.*huge"):
        experiment_preset("baseline", "huge")


@pytest.mark.parametrize(
    ("data", "key"),
    [
        ({"modle": {}}, "modle"),
        ({"loss": {"alpah": 0.5}}, "loss.alpah"),
        ({"model": {"pose_net": "baseline", "hidden": 3}}, "model.hidden"),
        ({"stage2": {"truncate": 2}}, "stage2.truncate"),
    ],
)
def test_unknown_keys_are_named(data, key):
    with pytest.raises(ConfigError, match=rf"^{key}: unknown \w+Config key"):
        config_from_dict(data)


def test_unknown_key_in_a_file_names_file_and_key(tmp_path):
    path = tmp_path / "run.yaml"
    path.write_text("name: x\noptim:\n  lr: 1.0e-4\n  momentum: 0.9\n")
    with pytest.raises(ConfigError, match=r"run\.yaml: optim\.momentum: unknown OptimConfig key"):
        load_config(path)


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"data": {"augment": "yes"}}, r"data\.augment: expected true or false"),
        ({"data": {"batch_size": 2.5}}, r"data\.batch_size: expected an integer"),
        ({"data": {"height": 100}}, r"data\.height: expected a positive multiple of 32"),
        ({"loss": {"alpha": "much"}}, r"loss\.alpha: expected a number"),
        ({"loss": {"alpha": 1.5}}, r"loss\.alpha: expected a value in \[0, 1\]"),
        ({"loss": {"norm": "l3"}}, r"loss\.norm: expected one of \['l1', 'l2'\]"),
        ({"loss": {"min_depth": 10.0, "max_depth": 5.0}}, r"loss\.max_depth"),
        ({"optim": {"lr": 0}}, r"optim\.lr: expected > 0"),
        ({"optim": {"gradient_clip": -1.0}}, r"optim\.gradient_clip"),
        ({"model": {"pose_net": "three_layer"}}, r"model\.pose_net"),
        ({"model": []}, r"model: expected a mapping of ModelConfig fields"),
        ({"data": {"source": "kitty"}}, r"data\.source: expected one of \['synthetic', 'kitti_odometry'"),
        (
            {"data": {"stage2_snippets": 8}, "stage2": {"snippets": 4}},
            r"data\.stage2_snippets: moved to stage2\.snippets",
        ),
        ({"model": {"pose_net": "one_layer"}}, r"stage2\.enabled: stage 2 trains the second layer"),
    ],
)
def test_bad_values_name_the_dotted_key(data, message):
    with pytest.raises(ConfigError, match=message):
        config_from_dict(data)


def test_partial_dicts_take_defaults_and_yaml_exponents_are_numbers(tmp_path):
    path = tmp_path / "short.yml"
    # YAML 1.1 reads 5e-4 (no dot) as a string; a hand-written file means the number
    path.write_text("name: mine\noptim:\n  lr: 5e-4\n  gradient_clip: null\nstage2:\n  truncate_every: 4\n")
    cfg = load_config(path)
    assert cfg.optim.lr == 5e-4 and isinstance(cfg.optim.lr, float)
    assert cfg.stage2.truncate_every == 4 and cfg.optim.gradient_clip is None
    assert cfg.model == ModelConfig() and cfg.loss == LossConfig() and cfg.data == DataConfig()
    assert config_from_dict({}) == ExperimentConfig()


def test_unreadable_files_name_file_and_line(tmp_path):
    bad_yaml = tmp_path / "bad.yaml"
    bad_yaml.write_text("name: x\nloss:\n  alpha: [1, 2\n")
    with pytest.raises(ConfigError, match=r"bad\.yaml, line \d+: invalid YAML"):
        load_config(bad_yaml)
    bad_json = tmp_path / "bad.json"
    bad_json.write_text('{\n  "name": "x",\n  "loss": {,}\n}\n')
    with pytest.raises(ConfigError, match=r"bad\.json, line 3: invalid JSON"):
        load_config(bad_json)
    with pytest.raises(ConfigError, match=r"\.toml"):
        save_config(tmp_path / "run.toml", ExperimentConfig())
    with pytest.raises(ConfigError, match="missing.yaml: cannot read"):
        load_config(tmp_path / "missing.yaml")


def test_configs_are_frozen():
    cfg = experiment_preset("two_stage", "smoke")
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.optim.lr = 1.0  # type: ignore[misc]
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.name = "other"  # type: ignore[misc]


losses = st.builds(
    LossConfig,
    alpha=st.floats(0.0, 1.0),
    norm=st.sampled_from(["l1", "l2"]),
    smoothness_weight=st.floats(0.0, 1.0),
    cycle_weight=st.floats(0.0, 1.0),
    automask=st.booleans(),
    min_depth=st.floats(1e-3, 1.0),
    max_depth=st.floats(2.0, 1e3),
    use_abs_appearance=st.booleans(),
    use_cycle=st.booleans(),
    scales=st.integers(1, 6),
)
optims = st.builds(
    OptimConfig,
    lr=st.floats(1e-8, 1.0),
    lr_drop_epoch=st.none() | st.integers(1, 100),
    lr_drop_factor=st.floats(1e-3, 1.0),
    epochs=st.integers(1, 100),
    gradient_clip=st.none() | st.floats(1e-6, 1e3),
    seed=st.integers(0, 2**31),
)


@st.composite
def experiments(draw):
    data = DataConfig(
        snippet_length=draw(st.integers(3, 11)),
        height=32 * draw(st.integers(1, 8)),
        width=32 * draw(st.integers(1, 20)),
        augment=draw(st.booleans()),
        batch_size=draw(st.integers(1, 8)),
    )
    stage2 = Stage2Config(
        enabled=draw(st.booleans()),
        snippets=draw(st.integers(1, 20)),
        truncate_every=draw(st.none() | st.integers(1, 16)),
        lr=draw(st.floats(1e-8, 1.0)),
    )
    return ExperimentConfig(
        draw(st.text(min_size=1, max_size=12)),
        ModelConfig(),
        data,
        draw(losses),
        draw(optims),
        stage2,
    )


@given(experiments())
def test_any_valid_config_round_trips_through_yaml_and_json_text(cfg):
    data = cfg.to_dict()
    assert config_from_dict(yaml.safe_load(yaml.safe_dump(data))) == cfg
    assert config_from_dict(json.loads(json.dumps(data))) == cfg


def test_deviations_are_off_in_the_paper_preset_and_without_deviations_restores_the_paper():
    from ltmvo.config import DEVIATIONS, without_deviations

    for variant in ("one_layer", "two_layer", "two_stage"):
        assert experiment_preset(variant, "tiny").model.first_layer_skip
        assert not experiment_preset(variant, "paper").model.first_layer_skip
    assert not experiment_preset("baseline", "tiny").model.first_layer_skip  # the pair net has no first layer
    tiny = experiment_preset("two_stage", "tiny")
    paper_method = without_deviations(tiny)
    for deviation in DEVIATIONS:
        assert deviation.value(paper_method) == deviation.paper
    # nothing else changes
    changed = {(deviation.section, deviation.field) for deviation in DEVIATIONS}
    for section in ("model", "data", "loss", "optim", "stage2"):
        ours, theirs = getattr(paper_method, section), getattr(tiny, section)
        for name in type(ours).__dataclass_fields__:
            if (section, name) not in changed:
                assert getattr(ours, name) == getattr(theirs, name), (section, name)


def test_an_earlier_config_file_with_the_stage2_count_in_data_still_loads(tmp_path):
    earlier = experiment_preset("stage2_49", "smoke").to_dict()
    earlier["data"]["stage2_snippets"] = earlier["stage2"].pop("snippets")  # the layout of earlier runs
    path = tmp_path / "config.yaml"
    path.write_text(yaml.safe_dump(earlier, sort_keys=False))
    with pytest.warns(ConfigWarning, match=r"data\.stage2_snippets is now stage2\.snippets"):
        assert load_config(path) == experiment_preset("stage2_49", "smoke")
    assert "stage2_snippets" not in yaml.safe_load(save_config(path, load_config(path)).read_text())["data"]


def test_stage1_and_stage2_share_one_schedule_with_its_checks():
    from ltmvo.config import Schedule

    assert issubclass(OptimConfig, Schedule) and issubclass(Stage2Config, Schedule)
    shared = {f.name for f in dataclasses.fields(Schedule)}
    assert shared == {"lr", "lr_drop_epoch", "lr_drop_factor", "epochs", "steps_per_epoch"}
    for cls in (OptimConfig, Stage2Config):
        with pytest.raises(ConfigError, match=r"lr_drop_factor: expected a value in \(0, 1\]"):
            cls(lr_drop_factor=0.0)
        with pytest.raises(ConfigError, match="epochs: expected a positive integer"):
            cls(epochs=0)
    assert not {"stage2_snippets"} & {f.name for f in dataclasses.fields(DataConfig)}


def test_an_earlier_config_file_with_retired_and_merged_fields_still_loads(tmp_path):
    earlier = experiment_preset("two_stage", "tiny").to_dict()
    earlier["model"].update(translation_scale=0.01, lstm_forget_bias=0.0, lstm_gate_norm=False)
    earlier["loss"].update(automask_from_step=0, second_layer_losses_from_step=0)
    earlier["loss"]["abs_appearance_depth_gradient"] = earlier["model"]["second_layer_input_gradient"]
    path = tmp_path / "config.yaml"
    path.write_text(yaml.safe_dump(earlier, sort_keys=False))
    with pytest.warns(ConfigWarning, match=r"model\.translation_scale is retired.*") as caught:
        assert load_config(path) == experiment_preset("two_stage", "tiny")
    message = str(caught[0].message)
    assert "abs_appearance_depth_gradient is now model.second_layer_input_gradient" in message
    assert "loss.automask_from_step is retired" in message and "lstm_gate_norm is retired" in message


@pytest.mark.parametrize(
    ("section", "name", "value", "match"),
    [
        ("model", "translation_scale", 0.1, r"model\.translation_scale: retired; the code computes only"),
        ("loss", "automask_from_step", 300, r"loss\.automask_from_step: retired"),
        ("loss", "abs_appearance_depth_gradient", True, r"merged into|moved to model\.second_layer_input_gradient"),
    ],
)
def test_an_earlier_config_at_a_value_the_code_no_longer_computes_is_refused(section, name, value, match):
    earlier = experiment_preset("two_stage", "tiny").to_dict()  # second_layer_input_gradient False
    earlier["loss"]["automask"] = True  # where masking is off, any automask_from_step is inert
    earlier[section][name] = value
    with pytest.raises(ConfigError, match=match):
        config_from_dict(earlier)


def test_the_memory_holds_one_snippet():
    base = experiment_preset("two_stage", "smoke")
    shorter = config_from_dict(merge_config_dicts(base.to_dict(), {"data": {"snippet_length": 5}}))
    assert shorter.model.memory_capacity == shorter.data.snippet_length == 5
    with pytest.raises(ConfigError, match=r"model\.memory_capacity: .*, data\.snippet_length = 5, got 7"):
        config_from_dict(
            merge_config_dicts(base.to_dict(), {"data": {"snippet_length": 5}, "model": {"memory_capacity": 7}})
        )
