"""The recipes' common command line: the data, the run, and the experiment's configuration.

Every recipe takes the same options; a recipe may add its own before parsing. The configuration is
built in layers, each over the one before: the ``--preset`` of the recipe's variant, then
``--config FILE`` (a run's ``config.yaml`` is valid input), then dotted overrides that follow the
config's field paths (``--data.batch_size 4``, ``--optim.lr 1e-3``, ``--model.first_layer_skip
false``), then the convenience flags ``--seed``, ``--stride`` and ``--pose-init``. ``--data KIND``
and ``--root PATH`` spell ``--data.source`` and ``--data.root``. ``--print-config`` prints the
result as YAML that ``--config`` reads back, and after it a ``run:`` section with the run's other
flags (:data:`RUN_FLAGS` and the recipe's own: ``preset``, ``out``, ``logger``, the sequences, ...);
``--config`` of the printed file gives the same run, and a flag on the command line still wins over
the file's ``run:`` value.

The dotted options come from the dataclasses' type hints and docstrings (jsonargparse). Parsing
imports neither torch nor Lightning, so ``--help`` is quick; every bad value is one line on stderr
naming the option (exit status 2), before any work starts.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import re
import sys
import typing
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, NoReturn

from ltmvo.config import (
    DATA_SOURCES,
    PROCEDURAL_INIT,
    VARIANTS,
    ConfigError,
    ExperimentConfig,
    config_yaml,
    experiment_preset,
    merge_config_dicts,
    read_config_dict,
)
from ltmvo.errors import LtmvoError
from recipes.experiment.args import RecipeArgs, TrainerOptions, with_overrides

if TYPE_CHECKING:
    import jsonargparse

__all__ = [
    "DATA_KINDS",
    "ACCELERATORS",
    "TrainerOptions",
    "RecipeArgs",
    "recipe_parser",
    "parse_recipe_args",
    "usage_error",
    "run_main",
    "open_experiment",
]

DATA_KINDS = DATA_SOURCES
ACCELERATORS = ("auto", "cpu", "gpu", "cuda", "mps", "tpu")
PRESETS = ("paper", "tiny", "smoke")
SECTIONS = ("model", "data", "loss", "optim", "stage2")
# Options that spell a dotted config option.
ALIASES = {"--data": "--data.source", "--root": "--data.root"}
#: The flags ``--print-config`` writes in its ``run:`` section (namespace names), besides the
#: recipe's own; the others are in the configuration (``--seed``, ``--stride``, ``--pose-init``,
#: ``--depth-init``)
#: or say what to do with an existing run folder (``--resume``, ``--overwrite``).
RUN_FLAGS = (
    "preset",
    "out",
    "train",
    "test",
    "split",
    "allow_missing",
    "gt_dir",
    "camera",
    "fov_deg",
    "max_diff",
    "accelerator",
    "devices",
    "strategy",
    "num_nodes",
    "quiet",
    "depth",
    "logger",
    "log_images_every",
    "init",
)


def usage_error(message: str) -> NoReturn:
    """One line on stderr, exit status 2 (argparse's convention for a bad command line)."""
    prog = Path(sys.argv[0]).name if sys.argv and sys.argv[0] else "recipe"
    print(f"{prog}: error: {' '.join(str(message).split())}", file=sys.stderr)
    raise SystemExit(2)


def run_main(main: Callable[[], object]) -> None:
    """Run a recipe's ``main``: an :class:`~ltmvo.errors.LtmvoError` that escapes it (a corrupt
    frame, a bad checkpoint, a run folder that holds another run) ends the recipe with one line on
    stderr naming its cause, exit status 2, no traceback."""
    try:
        main()
    except LtmvoError as error:
        prog = Path(sys.argv[0]).name if sys.argv and sys.argv[0] else "recipe"
        print(f"{prog}: error: {' '.join(str(error).split())}", file=sys.stderr)
        raise SystemExit(2) from None


def open_experiment(parser: RecipeParser, recipe: str, argv: Sequence[str] | None = None) -> tuple:
    """What a training recipe does first: parse, build the data, open the run folder.

    In this order, so that a bad option, a missing sequence or a weight file that cannot start the
    run (``--init``, ``--pose-init``, ``--depth-init``) is reported before the run folder is touched,
    and ``--overwrite`` never removes an input of the run. Returns ``(args, namespace, data, run)``:
    the :class:`RecipeArgs`, the full namespace (the recipe's own options), the
    :class:`~recipes.experiment.data.ExperimentData` and the
    :class:`~recipes.experiment.run_folder.RunFolder` (its ``config.yaml`` written).
    """
    args, ns = parse_recipe_args(parser, recipe, argv)
    # imported once the command line is parsed, so that --help needs neither torch nor Lightning
    from recipes.experiment.data import build_data
    from recipes.experiment.run_folder import open_run

    data = build_data(args, args.config.data)
    from recipes.experiment.pipeline import check_starting_weights

    check_starting_weights(args.config, init=args.init)
    selection = {
        "train": [source.name for source in data.train],
        "test": [source.name for source in data.test],
        "camera": args.camera,
        "fov_deg": args.fov_deg,
        "max_diff": args.max_diff,
        "gt_dir": None if args.gt_dir is None else str(Path(args.gt_dir).resolve()),
    }
    # the files the run reads once it has started (the --config file has been read already)
    inputs = {
        "--init": args.init,
        "--depth-init": _weights_file(args.config.model.depth_init),
        "--pose-init": _weights_file(args.config.model.pose_init),
        "--root": args.root,
    }
    run = open_run(
        args.out, args.config, resume=args.resume, overwrite=args.overwrite, selection=selection, inputs=inputs
    )
    return args, ns, data, run


def _weights_file(start: str | None) -> Path | None:
    """The file ``model.pose_init`` or ``model.depth_init`` names (None for none and for the built-in
    pretrainings)."""
    return None if start in (None, PROCEDURAL_INIT) else Path(start)


# --- the parser ----------------------------------------------------------------------------------


def _attribute_docs(cls: type) -> dict[str, str]:
    """Field name -> its text in the ``Attributes:`` sections of ``cls`` and its bases."""
    import docstring_parser

    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        for param in docstring_parser.parse(klass.__doc__ or "").params:
            docs[param.arg_name] = " ".join((param.description or "").split())
    return docs


def _config_options(parser: jsonargparse.ArgumentParser, base: ExperimentConfig) -> None:
    """``--name`` and ``--SECTION.FIELD`` for every config field, typed by its hint, defaulting to ``base``."""
    group = parser.add_argument_group(
        "configuration (defaults: the --preset's values; --config FILE and these options change them)"
    )
    group.add_argument("--name", type=str, default=base.name, help="a label for the run")
    for section in SECTIONS:
        cls = type(getattr(base, section))
        hints, docs = typing.get_type_hints(cls), _attribute_docs(cls)
        for f in dataclasses.fields(cls):
            option = f"--{section}.{f.name}"
            alias = next((a for a, o in ALIASES.items() if o == option), None)
            text = docs.get(f.name, f.name) + (f" Also {alias}." if alias else "")
            group.add_argument(option, type=hints[f.name], default=getattr(getattr(base, section), f.name), help=text)


def recipe_parser(description: str, *, config: bool = True) -> RecipeParser:
    """The recipes' common options; add recipe-specific ones with ``add_argument``.

    Args:
        description: the recipe's ``--help`` text (its docstring).
        config: whether the recipe trains (takes ``--config`` and the dotted config options);
            ``evaluate`` reads its configuration from the checkpoint.
    """
    return RecipeParser(description, config=config)


class RecipeParser:
    """The common options of :func:`recipe_parser`, built once the preset is known (its values are
    the dotted options' defaults). ``add_argument`` takes what argparse's does."""

    def __init__(self, description: str, *, config: bool) -> None:
        self.description, self.trains = description, config
        self.extra: list[tuple[tuple[Any, ...], dict[str, Any]]] = []

    def add_argument(self, *names: str, **kwargs: Any) -> None:
        self.extra.append((names, kwargs))

    @property
    def run_flags(self) -> tuple[str, ...]:
        """The namespace names of the ``run:`` section: :data:`RUN_FLAGS`, then the recipe's own."""
        own = [kwargs.get("dest") or names[0].lstrip("-").replace("-", "_") for names, kwargs in self.extra]
        return (*RUN_FLAGS, *own)

    def build(self, base: ExperimentConfig) -> jsonargparse.ArgumentParser:
        from jsonargparse import ArgumentParser, DefaultHelpFormatter

        class Formatter(argparse.RawDescriptionHelpFormatter, DefaultHelpFormatter):
            """The recipe's docstring as written, each option's type and default once."""

        parser = ArgumentParser(
            description=self.description,
            formatter_class=Formatter,
            exit_on_error=False,
            default_env=False,
        )
        data = parser.add_argument_group("data")
        if not self.trains:
            data.add_argument("--data", type=Literal[DATA_SOURCES], default="synthetic", help="kind of frame source")
            data.add_argument("--root", type=str | None, default=None, help="dataset root or video file")
        data.add_argument("--train", type=str, default="", help="training sequences, e.g. '00-08' (KITTI: the paper's)")
        data.add_argument("--test", type=str, default="", help="test sequences, e.g. '09,10'")
        data.add_argument("--split", type=str | None, default=None, help="a named split (replaces --train/--test)")
        data.add_argument(
            "--allow-missing", action="store_true", help="evaluate the sequences of --split that exist; list the rest"
        )
        data.add_argument("--gt-dir", type=str | None, default=None, help="folder of KITTI-format ground truth files")
        data.add_argument("--camera", type=int, default=2, help="KITTI camera index (0/1 grey, 2/3 colour)")
        data.add_argument("--fov-deg", type=float | None, default=None, help="horizontal field of view of a video")
        data.add_argument(
            "--max-diff", type=float, default=0.02, help="TUM: largest image/ground-truth stamp difference (s)"
        )
        data.add_argument(
            "--stride", type=int | None, default=None, help="use every N-th frame (the preset's data.stride otherwise)"
        )
        run = parser.add_argument_group("run")
        run.add_argument("--preset", type=Literal[PRESETS], default="tiny", help="model and input size")
        run.add_argument("--out", type=str | None, default=None, help="run folder (runs/<recipe>-<preset> otherwise)")
        run.add_argument("--accelerator", type=Literal[ACCELERATORS], default="auto", help="Lightning accelerator")
        run.add_argument("--devices", type=str, default="1", help="Lightning devices: a count, -1, 'auto' or '0,1'")
        run.add_argument("--strategy", type=str, default="auto", help="Lightning strategy, e.g. ddp")
        run.add_argument(
            "--num-nodes",
            type=int,
            default=1,
            help="Lightning num_nodes: machines of the run, one process per device on each (torchrun, SLURM)",
        )
        run.add_argument("--quiet", action="store_true", help="no progress bars")
        run.add_argument("--depth", action="store_true", help="also score single-view depth where it has ground truth")
        run.add_argument("--overwrite", action="store_true", help="clear an earlier run in --out first")
        if self.trains:
            run.add_argument("--config", type=str | None, default=None, help="config file (YAML/JSON) over the preset")
            run.add_argument("--print-config", action="store_true", help="print the configuration as YAML and exit")
            run.add_argument("--seed", type=int | None, default=None, help="optim.seed, over every other layer")
            run.add_argument(
                "--logger",
                type=Literal["csv", "tensorboard"],
                default="csv",
                help="csv: DIR/<stage>/logs; tensorboard: also DIR/<stage>/tensorboard, stage 1 with images",
            )
            run.add_argument(
                "--log-images-every", type=int, default=100, help="tensorboard: steps between image logs (0: none)"
            )
            run.add_argument(
                "--resume", action="store_true", help="continue the run in --out (its settings must be this run's)"
            )
            run.add_argument("--init", type=str | None, default=None, help="start from this ltmvo checkpoint's weights")
            run.add_argument(
                "--pose-init",
                type=str | None,
                default=None,
                help="model.pose_init: a FlowNet-S checkpoint for PEnc, 'procedural' (the built-in pretraining, "
                "cached after its first run) or 'none' (FlowNet's random initialisation)",
            )
            run.add_argument(
                "--depth-init",
                type=str | None,
                default=None,
                help="model.depth_init: a depth pretraining checkpoint, or torchvision ResNet weights for DEnc, "
                "'procedural' (the built-in pretraining, cached after its first run) or 'none' (random "
                "initialisation)",
            )
            _config_options(parser, base)
        for names, kwargs in self.extra:
            parser.add_argument(*names, **kwargs)
        return parser


def _negative_value_hint(text: str, argv: Sequence[str]) -> str | None:
    """The ``--OPT=VALUE`` form, where argparse read a value that starts with ``-`` as an option."""
    match = re.fullmatch(r"argument (--[\w.-]+): expected one argument", text)
    if not match:
        return None
    option = match.group(1)
    following = [argv[i + 1] for i, arg in enumerate(argv[:-1]) if arg == option and argv[i + 1].startswith("-")]
    if not following:
        return None
    return (
        f"{option}: the value {following[0]} starts with '-' and reads as an option; write it as "
        f"{option}={following[0]}"
    )


def _one_line(error: Exception, argv: Sequence[str] = ()) -> str:
    """jsonargparse's message for a bad value, as one line naming the option."""
    text = " ".join(str(error).split())
    hint = _negative_value_hint(text, argv)
    if hint is not None:
        return hint
    match = re.match(r'Parser key "([^"]+)": (.*)', text)
    if not match:
        return text
    key, rest = match.groups()
    option = f"--{key.replace('_', '-') if '.' not in key else key}"
    given = re.search(r"(?:Given|Got) value: (.*?)$", rest)
    value = given.group(1) if given else "?"
    literal = re.search(r"Literal\[(.*?)\]", rest)
    if literal:
        return f"{option}: expected one of {literal.group(1).replace(chr(39), '')}; got {value!r}"
    subtypes = re.search(r"Subtypes: \[(.*?)\]", rest)
    kinds = re.findall(r"<class '(\w+)'>", subtypes.group(1) if subtypes else rest.split(". Got")[0])
    if kinds:
        names = " or ".join("null" if k == "NoneType" else k for k in dict.fromkeys(kinds))
        return f"{option}: expected {names}; got {value!r}"
    return f"{option}: {rest}"


def _rewrite_aliases(argv: Sequence[str]) -> list[str]:
    out = []
    for arg in argv:
        name, eq, value = arg.partition("=")
        out.append(ALIASES[name] + eq + value if name in ALIASES else arg)
    return out


def _given_config_keys(argv: Sequence[str]) -> list[str]:
    """The dotted config options ``argv`` sets (``--optim.lr 1e-3`` -> ``optim.lr``), in order."""
    keys = []
    for arg in argv:
        name = arg.partition("=")[0]
        if name.startswith("--") and name[2:].split(".")[0] in SECTIONS and "." in name:
            keys.append(name[2:])
        elif name == "--name":
            keys.append("name")
    return keys


def _sequences(option: str, text: str, kind: str) -> tuple[str, ...]:
    """``"00-08"``, ``"09,10"`` or ``"0 3 5"``: KITTI-style ranges expand, keeping zero padding."""
    names: list[str] = []
    for part in text.replace(",", " ").split():
        if "-" in part and all(p.isdigit() for p in part.split("-", 1)):
            first, last = part.split("-", 1)
            if int(last) < int(first):
                usage_error(f"{option}: the range {part} is empty (write it first-last)")
            names.extend(f"{i:0{len(first)}d}" for i in range(int(first), int(last) + 1))
        else:
            names.append(part)
    numbered = {"synthetic": "synthetic seeds", "kitti_odometry": "KITTI odometry sequences"}
    for name in names:
        if kind in numbered and not name.isdigit():
            usage_error(f"{option}: {name!r} is not a sequence number ({numbered[kind]} are numbers, e.g. 00-08)")
    seen: set[str] = set()
    for name in names:
        if name in seen:
            usage_error(f"{option}: sequence {name} is listed twice")
        seen.add(name)
    return tuple(names)


def _devices(text: str, accelerator: str) -> int | str:
    value = text.strip()
    if value == "auto":
        return value
    if re.fullmatch(r"-1|[1-9]\d*", value):
        count: int | str = int(value)
    elif re.fullmatch(r"\d+(,\d+)+,?|\d+,", value):  # device indices (Lightning's "0,1" or "1,")
        count = value
    else:
        usage_error(f"--devices: expected a count, -1 (all), 'auto' or device indices like 0,1; got {text!r}")
    if accelerator in ("gpu", "cuda"):
        import torch

        have = torch.cuda.device_count()
        wanted = len([i for i in str(count).split(",") if i]) if isinstance(count, str) else count
        if wanted > have:
            usage_error(f"--devices {text}: this machine has {have} CUDA device(s)")
    return count


def _check_accelerator(accelerator: str) -> None:
    if accelerator in ("gpu", "cuda"):
        import torch

        if not torch.cuda.is_available():
            usage_error(f"--accelerator {accelerator}: CUDA is not available on this machine (use cpu or auto)")


def _starting_weights(option: str, value: str) -> str | None:
    """The config value of ``--pose-init`` or ``--depth-init``: 'procedural', None for 'none', or a file."""
    if value == PROCEDURAL_INIT:
        return value
    if value.lower() == "none":
        return None
    return str(_existing_file(option, value).resolve())


def _existing_file(option: str, value: str | None) -> Path | None:
    if value is None:
        return None
    path = Path(value)
    if not path.is_file():
        usage_error(f"{option}: {path} is not a file")
    return path


def _writable_folder(path: Path) -> Path:
    """``path`` (``--out``), once it is known that the folder can be created and written into."""
    from ltmvo.files import unwritable

    reason = unwritable(path, folder=True)
    if reason is not None:
        usage_error(f"--out: cannot write {path}: {reason}")
    return path


def _pre_parse(argv: Sequence[str]) -> tuple[str | None, str | None]:
    """``--preset`` (None where not given) and ``--config``, which the other options' defaults depend on."""
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--preset")
    pre.add_argument("--config")
    known, _ = pre.parse_known_args(argv)
    return known.preset, known.config


def _run_section(config_file: str | None, flags: Sequence[str]) -> dict[str, Any]:
    """The ``run:`` section of ``--config`` (``--print-config``'s output): flag name -> value."""
    if config_file is None:
        return {}
    try:
        section = read_config_dict(config_file).get("run", {})
    except ConfigError as error:
        where = "" if str(error).startswith(config_file) else f" {config_file}"
        usage_error(f"--config{where}: {error}")
    if not isinstance(section, dict):
        usage_error(f"--config {config_file}: run: expected a mapping of flags, got {type(section).__name__}")
    unknown = [key for key in section if key not in flags]
    if unknown:
        usage_error(f"--config {config_file}: run.{unknown[0]}: not a flag of this recipe (known: {', '.join(flags)})")
    return section


def _printed_config(config: ExperimentConfig, ns: Any, flags: Sequence[str], preset: str, out: Path) -> str:
    """``--print-config``'s output: the configuration, then the ``run:`` section of the other flags."""
    import yaml

    run = {name: getattr(ns, name, None) for name in flags}
    run.update(preset=preset, out=str(out))
    return config_yaml(config) + yaml.safe_dump({"run": run}, sort_keys=False)


def _nested(flat: dict[str, Any]) -> dict[str, Any]:
    nested: dict[str, Any] = {}
    for key, value in flat.items():
        section, _, name = key.partition(".")
        if name:
            nested.setdefault(section, {})[name] = value
        else:
            nested[key] = value
    return nested


def _flat(nested: dict[str, Any]) -> dict[str, Any]:
    return {
        f"{k}.{n}" if isinstance(v, dict) else k: (w if isinstance(v, dict) else v)
        for k, v in nested.items()
        for n, w in (v.items() if isinstance(v, dict) else [(None, v)])
    }


def _layered_config(variant: str, preset: str, config_file: str | None, ns: Any, argv: Sequence[str]) -> tuple:
    """The effective config and the overrides (nested dict) the command line made to the preset."""
    base = experiment_preset(variant, preset)
    base_flat = _flat(base.to_dict())
    overrides: dict[str, Any] = {}
    if config_file is not None:
        try:
            in_file = {k: v for k, v in read_config_dict(config_file).items() if k != "run"}
            from_file = _flat(merge_config_dicts({}, in_file))
            with_overrides(base, _nested(from_file))
        except ConfigError as error:
            where = "" if str(error).startswith(config_file) else f" {config_file}"
            usage_error(f"--config{where}: {error}")
        overrides.update({k: v for k, v in from_file.items() if base_flat.get(k, object()) != v and k != "name"})
        if "name" in from_file:
            overrides["name"] = from_file["name"]
    for key in _given_config_keys(argv):
        overrides[key] = ns[key]
    if ns.stride is not None:
        overrides["data.stride"] = ns.stride
    if ns.seed is not None:
        overrides["optim.seed"] = ns.seed
    if ns.pose_init is not None:
        overrides["model.pose_init"] = _starting_weights("--pose-init", ns.pose_init)
    if ns.depth_init is not None:
        overrides["model.depth_init"] = _starting_weights("--depth-init", ns.depth_init)
    root = overrides.get("data.root")
    if root is not None:
        if not Path(root).exists():
            usage_error(f"--root: {root} does not exist")
        overrides["data.root"] = str(Path(root).resolve())
    nested = _nested(overrides)
    try:
        config = with_overrides(base, nested)
    except ConfigError as error:
        option = str(error).split(":", 1)[0]
        usage_error(f"--{option}: {str(error).split(':', 1)[1].strip()}" if "." in option else str(error))
    return config, nested


def parse_recipe_args(parser: RecipeParser, recipe: str, argv: Sequence[str] | None = None) -> tuple[RecipeArgs, Any]:
    """Parse ``argv`` (``sys.argv[1:]`` by default); returns the common options and the full
    namespace (for the recipe's own options).

    Every check that needs no data runs here: a bad value, an empty range or a repeated sequence,
    a missing ``--root``, ``--init`` or ``--config``, an ``--out`` that cannot be written, a GPU
    where there is none. Each ends the recipe with one line naming the option (exit status 2).
    ``--print-config`` prints the configuration and exits (status 0).
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    if parser.trains:
        argv = _rewrite_aliases(argv)
    preset_name, config_file = _pre_parse(argv)
    run_defaults = _run_section(config_file, parser.run_flags) if parser.trains else {}
    if preset_name is None:
        preset_name = str(run_defaults.get("preset", "tiny"))
    if preset_name not in PRESETS:
        usage_error(f"--preset: expected one of {', '.join(PRESETS)}, got {preset_name!r}")
    variant = recipe if recipe in VARIANTS else "two_stage"
    try:
        base = experiment_preset(variant, preset_name)
        built = parser.build(base)
        if run_defaults:
            built.set_defaults({k: v for k, v in run_defaults.items() if k != "preset"})
        ns = built.parse_args(argv)
    except ConfigError as error:
        usage_error(str(error))
    except Exception as error:  # jsonargparse's ArgumentError: a bad value or an unknown option
        if type(error).__name__ != "ArgumentError":
            raise
        usage_error(_one_line(error, argv))
    if ns.stride is not None and ns.stride < 1:
        usage_error(f"--stride: expected a positive integer, got {ns.stride}")
    if parser.trains:
        config, overrides = _layered_config(variant, preset_name, config_file, ns, argv)
    else:
        if ns.root is not None and not Path(ns.root).exists():
            usage_error(f"--root: {ns.root} does not exist")
        data = {"source": ns.data, "root": None if ns.root is None else str(Path(ns.root).resolve())}
        if ns.stride is not None:
            data["stride"] = ns.stride
        config, overrides = with_overrides(base, {"data": data}), {"data": data}
    kind = config.data.source
    if kind != "synthetic" and config.data.root is None:
        usage_error(f"--data {kind} needs --root (the dataset's location)")
    if ns.camera not in (0, 1, 2, 3):
        usage_error(f"--camera: expected 0, 1, 2 or 3 (KITTI's cameras), got {ns.camera}")
    if ns.fov_deg is not None and not (math.isfinite(ns.fov_deg) and 0 < ns.fov_deg < 180):
        usage_error(f"--fov-deg: expected an angle in (0, 180) degrees, got {ns.fov_deg}")
    if not (math.isfinite(ns.max_diff) and ns.max_diff > 0):
        usage_error(f"--max-diff: expected a positive number of seconds, got {ns.max_diff}")
    if ns.gt_dir is not None and not Path(ns.gt_dir).is_dir():
        usage_error(f"--gt-dir: {ns.gt_dir} is not a folder")
    if getattr(ns, "log_images_every", 0) < 0:
        usage_error(f"--log-images-every: expected a step count >= 0, got {ns.log_images_every}")
    logging = {"logger": getattr(ns, "logger", "csv"), "log_images_every": getattr(ns, "log_images_every", 100)}
    resume = bool(getattr(ns, "resume", False))
    if resume and ns.overwrite:
        usage_error("--resume and --overwrite exclude each other (continue the run, or replace it)")
    init = _existing_file("--init", getattr(ns, "init", None))
    if init is not None and getattr(ns, "depth_init", None) is not None:
        usage_error("--depth-init: --init already gives every weight, the depth net's included")
    _check_accelerator(ns.accelerator)
    devices = _devices(ns.devices, ns.accelerator)
    if ns.num_nodes < 1:
        usage_error(f"--num-nodes: expected a positive number of machines, got {ns.num_nodes}")
    out = _writable_folder(Path(ns.out) if ns.out else Path("runs") / f"{recipe}-{preset_name}")
    if getattr(ns, "print_config", False):
        print(_printed_config(config, ns, parser.run_flags, preset_name, out), end="")
        raise SystemExit(0)
    checkpoint = getattr(ns, "checkpoint", None)
    args = RecipeArgs(
        config=config,
        overrides=overrides,
        train=_sequences("--train", ns.train, kind),
        test=_sequences("--test", ns.test, kind),
        split=ns.split,
        allow_missing=ns.allow_missing,
        gt_dir=None if ns.gt_dir is None else Path(ns.gt_dir),
        camera=ns.camera,
        fov_deg=ns.fov_deg,
        max_diff=ns.max_diff,
        preset=preset_name,
        out=out,
        trainer=TrainerOptions(
            accelerator=ns.accelerator,
            devices=devices,
            strategy=ns.strategy,
            num_nodes=ns.num_nodes,
            quiet=ns.quiet,
            **logging,
        ),
        resume=resume,
        overwrite=ns.overwrite,
        depth=ns.depth,
        checkpoint=None if checkpoint is None else Path(checkpoint),
        init=init,
    )
    return args, ns
