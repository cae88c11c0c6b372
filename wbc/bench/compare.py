"""``teleop bench cycle --compare REV``: this tree's cycle against another revision's, interleaved in one run.

The other revision is laid out in a temporary directory (``git archive REV``) and its kernels are built there
with this venv's Python against the same Pinocchio, coal, proxsuite and Eigen wheels (``setup.py build_ext
--inplace``, as ``make`` builds them). Then each round runs ``teleop bench cycle`` of one tree and of the
other, each in its own interpreter (the other tree first on its ``PYTHONPATH``), the order alternating from
round to round, so that both see the same minutes of a machine whose speed drifts. Each run leaves its table
as JSON; the comparison reads the medians and p99s of each stage, the deadline misses and the spin floor's.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tarfile
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

#: The command that runs ``teleop bench cycle`` of whichever tree is first on the path.
_BENCH = "import sys; from wbc.cli import main; sys.exit(main(sys.argv[1:]))"


@dataclass(frozen=True)
class Tree:
    """A tree whose cycle is benchmarked: its label and its root (None: this installed tree)."""

    label: str
    root: Path | None


def repository() -> Path:
    """The root of the git repository this package lives in."""
    here = Path(__file__).resolve().parent
    top = subprocess.run(
        ["git", "-C", str(here), "rev-parse", "--show-toplevel"], capture_output=True, text=True, check=False
    )
    if top.returncode:
        raise SystemExit(f"teleop: error: --compare needs the package's git repository: {top.stderr.strip()}")
    return Path(top.stdout.strip())


def build_revision(revision: str, into: Path, say: Callable[[str], None] = print) -> Path:
    """Lay ``revision`` out under ``into`` and build its kernels; returns its root. SystemExit (one line)
    if git does not know the revision or its build fails."""
    repo = repository()
    archive = into / "tree.tar"
    made = subprocess.run(
        ["git", "-C", str(repo), "archive", "--format=tar", "-o", str(archive), revision],
        capture_output=True,
        text=True,
        check=False,
    )
    if made.returncode:
        raise SystemExit(f"teleop: error: --compare {revision}: {made.stderr.strip()}")
    root = into / "tree"
    with tarfile.open(archive) as tar:
        tar.extractall(root, filter="data")
    say(f"building the kernels of {revision} in {root} (a few minutes)")
    built = subprocess.run(
        [sys.executable, "setup.py", "-q", "build_ext", "--inplace"],
        cwd=root,
        capture_output=True,
        text=True,
        check=False,
    )
    if built.returncode:
        tail = built.stderr.strip().splitlines()[-1:] or ["(no output)"]
        raise SystemExit(f"teleop: error: --compare {revision}: its kernels did not build: {tail[0]}")
    return root


def run_bench(tree: Tree, seconds: float, scenario: Path | None, out: Path) -> dict:
    """One ``teleop bench cycle`` of ``tree`` in its own interpreter; its JSON table."""
    environment = dict(os.environ)
    cwd = None
    if tree.root is not None:
        environment["PYTHONPATH"] = os.pathsep.join(
            filter(None, (str(tree.root), environment.get("PYTHONPATH")))
        )
        cwd = tree.root
    command = [
        sys.executable,
        "-c",
        _BENCH,
        "bench",
        "cycle",
        "--seconds",
        f"{seconds:g}",
        "--json",
        str(out),
    ]
    if scenario is not None:
        command += ["--scenario", str(scenario.resolve())]
    done = subprocess.run(command, cwd=cwd, env=environment, capture_output=True, text=True, check=False)
    if done.returncode:
        tail = done.stderr.strip().splitlines()[-1:] or ["(no output)"]
        raise SystemExit(f"teleop: error: the bench of {tree.label} failed: {tail[0]}")
    return json.loads(out.read_text())


def compare(
    revision: str, seconds: float, rounds: int, scenario: Path | None, say: Callable[[str], None] = print
) -> dict:
    """Build ``revision``, run ``rounds`` interleaved rounds of both trees, print the comparison and return
    it (per tree: its runs' tables)."""
    with tempfile.TemporaryDirectory(prefix="teleop-compare-") as scratch:
        trees = (Tree("this tree", None), Tree(revision, build_revision(revision, Path(scratch), say)))
        runs: dict[str, list[dict]] = {tree.label: [] for tree in trees}
        for k in range(rounds):
            for tree in trees if k % 2 == 0 else trees[::-1]:
                say(f"round {k + 1}/{rounds}: {tree.label}, {seconds:g} s paced")
                table = run_bench(
                    tree, seconds, scenario, Path(scratch) / f"{k}-{len(runs[tree.label])}.json"
                )
                runs[tree.label].append(table)
    report(runs, "this tree", revision, say)
    return runs


def _stage(table: dict, name: str) -> dict | None:
    return next((row for row in table["rows"] if row["stage"] == name), None)


def report(runs: dict[str, list[dict]], ours: str, theirs: str, say: Callable[[str], None] = print) -> None:
    """Per round and tree: the cycle's median and p99, the loop's, the deadline misses against the spin
    floor's; then each stage's median over the rounds and the ratio of the cycle medians."""
    say(f"{'round':<7}{'tree':<14}{'cycle med':>10}{'cycle p99':>10}{'loop med':>10}{'misses':>8}{'spin':>6}")
    cycle = "cycle (all stages)"
    for k in range(len(runs[ours])):
        for label in (ours, theirs):
            table = runs[label][k]
            row = _stage(table, cycle)
            spin = next((f["deadline_misses"] for f in table["floors"] if f["kind"] == "spin"), -1)
            say(
                f"{k + 1:<7}{label[:13]:<14}{row['median_us']:>10.1f}{row['p99_us']:>10.1f}"
                f"{table['loop_median_us']:>10.0f}{table['deadline_misses']:>8d}{spin:>6d}"
            )
    ratios = [
        _stage(a, cycle)["median_us"] / _stage(b, cycle)["median_us"]
        for a, b in zip(runs[ours], runs[theirs], strict=True)
    ]
    say(f"cycle median, {ours} / {theirs}, per round: " + ", ".join(f"{r:.2f}" for r in ratios))
    names = [row["stage"] for row in runs[ours][0]["rows"]]
    other = [row["stage"] for row in runs[theirs][0]["rows"]]
    say(f"stage medians over the rounds (µs): {ours} | {theirs}")
    for name in dict.fromkeys(names + other):
        cells = []
        for label in (ours, theirs):
            values = [row["median_us"] for table in runs[label] if (row := _stage(table, name)) is not None]
            cells.append(f"{np.median(values):8.1f}" if values else f"{'—':>8}")
        say(f"  {name:<22}{cells[0]} | {cells[1]}")
