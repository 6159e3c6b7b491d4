"""The README's quoted output of ``make run`` is what the committed code prints: its
in-process twin (the same seed, iterations and defaults; the transports give the same
returns bit for bit, tests/test_ros_learning.py) runs here and must print the quoted lines
(issue 24, item 2)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from rpgpe_learner import cli

ROOT = Path(__file__).resolve().parents[1]
MARK = "<!-- the output of make run: tests/test_readme.py checks it -->"


def _make_default(name: str) -> str:
    m = re.search(rf"^{name} \?= (\S+)$", (ROOT / "Makefile").read_text(), re.M)
    assert m, f"Makefile: expected '{name} ?= ...'"
    return m.group(1)


def test_the_quoted_make_run_output_is_the_committed_codes(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    readme = (ROOT / "README.md").read_text()
    assert MARK in readme, "README.md: the quoted make run output lost its marker"
    block = readme.split(MARK, 1)[1].split("```", 2)[1]
    quoted = [line for line in block.splitlines() if line.startswith("rpgpe: ")]
    assert len(quoted) == 2, quoted
    seed, iterations = _make_default("SEED"), _make_default("ITERATIONS")
    args = ["learn", "--task", "cartpole", "--method", "riwpgpe", "--seed", seed,
            "--iterations", iterations, "--no-record", "--quiet", "--run-dir",
            str(tmp_path / "twin")]  # fmt: skip
    assert cli.main(args) == 0
    printed = capsys.readouterr().out.splitlines()
    for line in quoted:
        assert line in printed, f"README.md quotes {line!r}; the committed code prints {printed}"
