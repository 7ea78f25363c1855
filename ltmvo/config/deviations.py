"""The tables of the deviations from the paper that README.md and docs/design.md show, written
from :data:`ltmvo.config.DEVIATIONS`.

README.md lists the deviations the default recipe uses, docs/design.md every entry. Each row
gives the field, the paper's value, the default recipe's, one line on why, and a link to the
RESULTS.md section that measures it. In each document the table sits between :data:`TABLE_START`
and :data:`TABLE_END`; ``python -m ltmvo.config.deviations`` prints both tables and ``--write``
rewrites them in place.

Example:
    >>> table = deviation_table(used_only=True)
    >>> table.splitlines()[2].startswith("| `model.first_layer_skip` | `False` | `True` |")
    True
"""

from __future__ import annotations

import argparse
import re
import sys
from collections.abc import Sequence
from pathlib import Path

from ltmvo.config.presets import DEVIATIONS, default_recipe_config

__all__ = ["TABLE_START", "TABLE_END", "DOCUMENTS", "heading_anchor", "deviation_table", "with_deviation_table"]

TABLE_START = "<!-- generated from ltmvo.config.DEVIATIONS by python -m ltmvo.config.deviations --write -->"
TABLE_END = "<!-- end of the generated table -->"

#: The documents that show a table, relative to the repository root, with whether they list only
#: the deviations the default recipe uses and the path to RESULTS.md from there.
DOCUMENTS: dict[str, tuple[bool, str]] = {"README.md": (True, "RESULTS.md"), "docs/design.md": (False, "../RESULTS.md")}


def heading_anchor(heading: str) -> str:
    """GitHub's anchor of a Markdown heading: lower case, punctuation other than ``-`` and ``_``
    dropped, spaces as hyphens.

    Example:
        >>> heading_anchor("The pose side's candidates (2026-12-18)")
        'the-pose-sides-candidates-2026-12-18'
    """
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def _literal(value: object) -> str:
    return f'`"{value}"`' if isinstance(value, str) else f"`{value!r}`"


def deviation_table(*, used_only: bool, results_path: str = "RESULTS.md") -> str:
    """The Markdown table of :data:`~ltmvo.config.DEVIATIONS`.

    Args:
        used_only: only the deviations the default recipe uses (README's table), else every entry.
        results_path: the path to RESULTS.md from the document that shows the table.

    Returns:
        The table's lines, each ended by a newline.
    """
    default = default_recipe_config()
    lines = ["| field | the paper | the default recipe | why | measured |", "|---|---|---|---|---|"]
    for deviation in DEVIATIONS:
        if used_only and not deviation.used_by(default):
            continue
        paper, ours = _literal(deviation.paper), _literal(deviation.value(default))
        label = re.sub(r" \(\d{4}-\d{2}-\d{2}\)$", "", deviation.results)  # the heading without its date
        link = f"[{label}]({results_path}#{heading_anchor(deviation.results)})"
        lines.append(f"| `{deviation.name}` | {paper} | {ours} | {deviation.why} | {link} |")
    return "\n".join(lines) + "\n"


def with_deviation_table(text: str, table: str, *, what: str = "the document") -> str:
    """``text`` with the lines between :data:`TABLE_START` and :data:`TABLE_END` replaced by ``table``.

    Raises:
        ValueError: ``text`` does not hold each marker once, the start on a line of its own before
            the end; the message names ``what``.
    """
    start, end = text.find(TABLE_START + "\n"), text.find(TABLE_END)
    if start < 0 or end < start or text.count(TABLE_START) != 1 or text.count(TABLE_END) != 1:
        raise ValueError(f"{what}: expected the line {TABLE_START!r} once, then {TABLE_END!r} once")
    head = start + len(TABLE_START) + 1
    return text[:head] + table + text[end:]


def main(argv: Sequence[str] | None = None) -> int:
    """Print each document's table of the deviations, or with ``--write`` rewrite it there."""
    parser = argparse.ArgumentParser(prog="python -m ltmvo.config.deviations", description=main.__doc__)
    parser.add_argument("--write", action="store_true", help="rewrite the tables in the documents under --root")
    parser.add_argument("--root", type=Path, default=Path("."), help="the repository root (default: .)")
    args = parser.parse_args(argv)
    for document, (used_only, results_path) in DOCUMENTS.items():
        table = deviation_table(used_only=used_only, results_path=results_path)
        if not args.write:
            print(f"{document}:\n\n{table}")
            continue
        path = args.root / document
        try:
            text = path.read_text()
        except OSError as error:
            parser.error(f"--root: cannot read {path}: {error.strerror}")
        try:
            path.write_text(with_deviation_table(text, table, what=str(path)))
        except ValueError as error:
            parser.error(str(error))
    return 0


if __name__ == "__main__":
    sys.exit(main())
