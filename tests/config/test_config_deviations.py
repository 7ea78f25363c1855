"""The deviations from the paper: one list (ltmvo.config.DEVIATIONS), and the tables of README.md and
docs/design.md written from it."""

from __future__ import annotations

import dataclasses
import doctest
import re
import shutil

import pytest

import ltmvo.config.deviations
import ltmvo.config.presets
from ltmvo.config import DEVIATIONS, SIZE_PRESETS, VARIANTS, DataConfig, LossConfig, ModelConfig, experiment_preset
from ltmvo.config.deviations import (
    DOCUMENTS,
    TABLE_END,
    TABLE_START,
    deviation_table,
    heading_anchor,
    main,
    with_deviation_table,
)
from ltmvo.config.presets import DEFAULT_RECIPE, default_recipe_config
from recipes.experiment.cli import parse_recipe_args, recipe_parser
from tests.helpers import ROOT

SECTIONS = {"model": ModelConfig, "data": DataConfig, "loss": LossConfig}


def _headings(text: str) -> list[str]:
    return re.findall(r"^#{1,6} (.+?)\s*$", text, re.M)


@pytest.mark.parametrize("document", sorted(DOCUMENTS))
def test_each_documents_table_is_what_deviations_writes(document):
    text = (ROOT / document).read_text()
    used_only, results_path = DOCUMENTS[document]
    table = deviation_table(used_only=used_only, results_path=results_path)
    assert with_deviation_table(text, table, what=document) == text, (
        f"{document}: the table of the deviations differs from ltmvo.config.DEVIATIONS; "
        "run python -m ltmvo.config.deviations --write"
    )


def test_readme_lists_exactly_the_deviations_the_default_recipe_uses_and_design_md_all():
    readme, design = ((ROOT / name).read_text() for name in ("README.md", "docs/design.md"))
    default = default_recipe_config()
    for deviation in DEVIATIONS:
        row = f"| `{deviation.name}` |"
        assert (row in readme) == deviation.used_by(default), deviation.name
        assert row in design, deviation.name
    assert sum(deviation.used_by(default) for deviation in DEVIATIONS) >= 1


def test_each_deviation_links_to_one_results_section_with_it_and_without_it():
    results = (ROOT / "RESULTS.md").read_text()
    headings = _headings(results)
    anchors = [heading_anchor(heading) for heading in headings]
    for deviation in DEVIATIONS:
        assert headings.count(deviation.results) == 1, (deviation.name, deviation.results)
        assert anchors.count(heading_anchor(deviation.results)) == 1, deviation.name
        section = results.split(deviation.results, 1)[1]
        section = section[: re.search(r"^## ", section + "\n## ", re.M).start()]
        assert deviation.field in section, (deviation.name, "is not named in its section")


def test_the_anchor_is_githubs():
    assert (
        heading_anchor("A deviation measured again at the default: `first_layer_skip`")
        == "a-deviation-measured-again-at-the-default-first_layer_skip"
    )
    assert heading_anchor("The CPU presets' constants") == "the-cpu-presets-constants"
    assert (
        heading_anchor("Depth: steps, and one image path (2026-12-18)") == "depth-steps-and-one-image-path-2026-12-18"
    )


def test_each_entry_is_a_field_at_the_papers_value_by_default_with_one_short_line_of_why():
    names = [deviation.name for deviation in DEVIATIONS]
    assert len(set(names)) == len(names)
    for deviation in DEVIATIONS:
        cls = SECTIONS[deviation.section]
        assert deviation.field in {f.name for f in dataclasses.fields(cls)}, deviation.name
        assert getattr(cls(), deviation.field) == deviation.paper, deviation.name  # the schema's default
        why = deviation.why
        assert why and "\n" not in why and "|" not in why and len(why) <= 110, (deviation.name, len(why))
        assert not re.search(r"\d+(\.\d+)? ?(%|min|s)\b", why), (deviation.name, "a measurement belongs in RESULTS.md")


def test_the_paper_preset_keeps_every_one_and_what_the_default_keeps_no_preset_sets():
    default = default_recipe_config()
    for variant in VARIANTS:
        paper = experiment_preset(variant, "paper")
        assert not [d.name for d in DEVIATIONS if d.used_by(paper)], variant
    for deviation in DEVIATIONS:
        if deviation.used_by(default):
            continue
        for variant in VARIANTS:
            for size in SIZE_PRESETS:
                assert not deviation.used_by(experiment_preset(variant, size)), (deviation.name, variant, size)


def test_the_default_recipe_is_what_two_stage_parses_without_options():
    args, _ = parse_recipe_args(recipe_parser("two_stage"), "two_stage", [])
    assert DEFAULT_RECIPE == ("two_stage", "tiny")
    assert args.config == default_recipe_config()


def test_write_rewrites_the_tables_in_place(tmp_path, capsys):
    for document in DOCUMENTS:
        (tmp_path / document).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(ROOT / document, tmp_path / document)
    stale = (tmp_path / "README.md").read_text().replace("| `data.stride` |", "| `data.stride (stale)` |")
    (tmp_path / "README.md").write_text(stale)
    assert main(["--write", "--root", str(tmp_path)]) == 0
    for document in DOCUMENTS:
        assert (tmp_path / document).read_text() == (ROOT / document).read_text()
    assert main([]) == 0
    printed = capsys.readouterr().out
    assert all(f"{document}:" in printed for document in DOCUMENTS)
    assert deviation_table(used_only=True) in printed


def test_a_document_without_its_markers_is_refused_naming_it(tmp_path, capsys):
    with pytest.raises(ValueError, match="notes.md: expected the line"):
        with_deviation_table("no table here\n", "| a |\n", what="notes.md")
    with pytest.raises(ValueError, match="notes.md"):
        with_deviation_table(f"{TABLE_START}\n{TABLE_END}\n{TABLE_START}\n", "| a |\n", what="notes.md")
    (tmp_path / "docs").mkdir()
    (tmp_path / "README.md").write_text("# no table\n")
    with pytest.raises(SystemExit):
        main(["--write", "--root", str(tmp_path)])
    assert "README.md: expected the line" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["--write", "--root", str(tmp_path / "missing")])
    assert "--root: cannot read" in capsys.readouterr().err


@pytest.mark.parametrize("module", [ltmvo.config.presets, ltmvo.config.deviations], ids=lambda m: m.__name__)
def test_the_examples_in_the_docstrings_run(module):
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS)
    assert result.attempted > 0 and result.failed == 0
