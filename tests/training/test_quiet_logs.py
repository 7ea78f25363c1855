"""A default run's logs: no third-party tips or deprecation warnings, and stdout's table is results.md's."""

from __future__ import annotations

import logging
import warnings

import pytest
from pytorch_lightning.utilities.rank_zero import rank_zero_info

from ltmvo.training.trainer import quiet_lightning

# what Lightning and torch print on a default run unless filtered, in the words they use
THIRD_PARTY = ("Tip:", "litlogger", "LeafSpec", "deprecated", "across ranks", "Warning")


def test_quiet_lightning_drops_the_tip_and_keeps_other_messages(caplog):
    quiet_lightning()
    with caplog.at_level(logging.INFO, logger="pytorch_lightning.utilities.rank_zero"):
        rank_zero_info("💡 Tip: For seamless cloud logging, try installing litlogger")
        rank_zero_info("GPU available: False, used: False")
    assert [r.getMessage() for r in caplog.records] == ["GPU available: False, used: False"]


# Lightning's warnings that a default run raises, and the modules that raise them
LIGHTNING_WARNINGS = [
    ("pytorch_lightning.utilities._pytree", "`isinstance(treespec, LeafSpec)` is deprecated, use ...", FutureWarning),
    ("pytorch_lightning.utilities.data", "Total length of `list` across ranks is zero.", UserWarning),
    ("pytorch_lightning.loops.fit_loop", "Found 172 module(s) in eval mode at the start of training.", UserWarning),
]


def _warn_from(module: str, message: str, category: type[Warning]) -> None:
    code = compile(f"import warnings\nwarnings.warn({message!r}, {category.__name__})", module, "exec")
    exec(code, {"__name__": module})


@pytest.mark.parametrize(("module", "message", "category"), LIGHTNING_WARNINGS)
def test_quiet_lightning_drops_lightnings_warnings_only_where_they_arise(module, message, category):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        quiet_lightning()
        _warn_from(module, message, category)
        _warn_from("mypackage.train", message, category)  # the same words elsewhere still show
    assert [w.filename for w in caught] == ["mypackage.train"]


def test_a_default_run_prints_no_third_party_warning_and_results_md_rows(smoke_baseline):
    out, proc = smoke_baseline.out, smoke_baseline.proc  # Python's default warning filters
    said = [line for line in proc.stderr.splitlines() if any(word in line for word in THIRD_PARTY)]
    assert not said, "\n".join(said)
    assert "Modules in train mode" in proc.stderr  # Lightning's own summary is still shown

    def rows(text: str) -> list[str]:
        return [line for line in text.splitlines() if line.startswith("|")]

    results = rows((out / "results.md").read_text())
    assert any(line.startswith("| straight_line |") for line in results)
    assert rows(proc.stdout) == results


def test_parsing_a_recipes_command_line_warns_nothing(tmp_path):
    from recipes.experiment.cli import parse_recipe_args, recipe_parser

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a deprecation warning of jsonargparse's fails here
        args, _ = parse_recipe_args(recipe_parser("t"), "two_stage", ["--preset", "smoke", "--out", str(tmp_path)])
    assert args.preset == "smoke"
