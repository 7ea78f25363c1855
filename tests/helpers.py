"""What several test modules share: the repository's root, where the recipes and the README are."""

from __future__ import annotations

from pathlib import Path

#: The repository's root (the recipes run from it, as users run them).
ROOT = Path(__file__).resolve().parents[1]
