"""bench/training.py: two trees' stage-1 steps timed side by side, with their loss terms compared."""

from __future__ import annotations

import subprocess
import sys

import pytest

from bench.common import ROOT
from bench.training import compare_steps, terms_disagreement, worktree


def test_one_tree_times_its_steps_and_reports_its_terms_and_its_ltmvo():
    times, terms, origins = compare_steps({"this tree": ROOT}, "smoke", 1, steps=1, warmup=0, threads=1)
    assert len(times["this tree"]) == 1 and times["this tree"][0] > 0
    assert {"appearance", "smoothness", "total"} <= set(terms["this tree"])
    assert origins["this tree"] == str(ROOT / "ltmvo")


def test_a_worktree_of_a_revision_holds_its_files_and_is_removed_afterwards():
    with worktree("HEAD") as other:
        assert (other / "ltmvo" / "__init__.py").is_file()
    assert not other.exists()


# in the default run: one tree's steps and a worktree, each on its own (the two tests above)
@pytest.mark.slow
def test_against_a_worktree_times_both_trees_on_the_same_computation():
    with worktree("HEAD") as other:
        assert (other / "ltmvo" / "__init__.py").is_file()
        times, terms, origins = compare_steps(
            {"HEAD": other, "this tree": ROOT}, "smoke", 1, steps=2, warmup=0, threads=1
        )
    assert not other.exists()  # the worktree is removed afterwards
    assert all(len(t) == 2 and min(t) > 0 for t in times.values())
    # each worker imported its own tree's ltmvo
    assert origins["HEAD"].startswith(str(other)) and origins["this tree"] == str(ROOT / "ltmvo")
    worst, unmatched = terms_disagreement(terms["HEAD"], terms["this tree"])
    assert not unmatched and worst <= 1e-5
    assert {"appearance", "smoothness", "total"} <= set(terms["HEAD"])


def test_terms_disagreement_finds_the_largest_relative_difference_and_unmatched_terms():
    worst, unmatched = terms_disagreement({"a": 1.0, "b": 2.0, "c": 1.0}, {"a": 1.0, "b": 2.2})
    assert worst == pytest.approx(0.1) and unmatched == ["c"]


def test_a_revision_that_does_not_exist_is_refused_before_any_work():
    with pytest.raises(ValueError, match="--against no-such-rev"):
        with worktree("no-such-rev"):
            pass
    done = subprocess.run(
        [sys.executable, "bench/run.py", "--only", "training", "--against", "no-such-rev"],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    assert done.returncode == 2 and "--against: 'no-such-rev' is not a commit" in done.stderr
    done = subprocess.run(
        [sys.executable, "bench/run.py", "--only", "data", "--against", "HEAD"],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    assert done.returncode == 2 and "--only training" in done.stderr
