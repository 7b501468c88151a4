"""Hostile command lines: every bad flag or target is one line on stderr and exit 2,
and nothing on disk is touched. A table of argv -> the exact message (``{tmp}`` is the
test's folder), then the cases that need processes: concurrent repairs of one posterior."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from sortsketch.cli import main
from sortsketch.repair.posterior import load_posterior

BIG = """program big;
states "a", "b";
input x: number;
hole h1 ~ uniform(0, 100, step=1);
hole h2 ~ uniform(0, 100, step=1);
hole h3 ~ uniform(0, 100, step=1);
hole h4 ~ uniform(0, 100, step=1);
transition { if (x > h1 + h2 + h3 + h4) { return "b"; } }
"""

CASES: list[tuple[list[str], str]] = [
    (["session", "neck", "--window-ms", "inf"],
     "sortsketch session: error: argument --window-ms: inf is outside [0, 3600000] (see --help)"),
    (["repair", "neck", "{tmp}/r.jsonl", "--window-ms", "nan"],
     "sortsketch repair: error: argument --window-ms: nan is outside [0, 3600000] (see --help)"),
    (["correct", "neck", "{tmp}/r.jsonl", "--window-ms", "1e400"],
     "sortsketch correct: error: argument --window-ms: 1e400 is outside [0, 3600000] "
     "(see --help)"),
    (["session", "neck", "--duration", "inf"],
     "sortsketch session: error: argument --duration: inf is outside (0, 86400] (see --help)"),
    (["run", "neck", "--fast", "--duration", "-3"],
     "sortsketch run: error: argument --duration: -3 is outside (0, 86400] (see --help)"),
    (["run", "neck", "--fast", "--seed", "-1"],
     "sortsketch run: error: argument --seed: -1 is outside [0, 4294967295] (see --help)"),
    (["session", "neck", "--seed", "1" + "0" * 400],
     "sortsketch session: error: argument --seed: " + "1" + "0" * 400
     + " is outside [0, 4294967295] (see --help)"),
    (["simulate", "qa", "--seed", "x", "--out", "{tmp}/s.jsonl"],
     "sortsketch simulate: error: argument --seed: expected a number, got 'x' (see --help)"),
    (["session", "neck", "--iterations", "0"],
     "sortsketch session: error: argument --iterations: 0 is outside [1, 100000] (see --help)"),
    (["experiment", "simulation", "--runs", "1e9"],
     "sortsketch experiment simulation: error: argument --runs: expected a number, got '1e9' "
     "(see --help)"),
    (["experiment", "simulation", "--quick", "--out", "{tmp}/r.jsonl"],
     "sortsketch: error: --out {tmp}/r.jsonl: exists and is not a folder"),
    (["apply", "neck", "--holes", "{tmp}/h.json", "--out", "{tmp}"],
     "sortsketch: error: {tmp}: not a regular file (a directory); refusing to replace it"),
    (["apply", "neck", "--holes", "{tmp}/h.json", "--out", "/dev/null"],
     "sortsketch: error: /dev/null: not a regular file (a device); refusing to replace it"),
    (["repair", "neck", "{tmp}/tapped.jsonl", "--save-posterior", "{tmp}"],
     "sortsketch: error: {tmp}: not a regular file (a directory); refusing to replace it"),
    (["repair", "neck", "{tmp}/tapped.jsonl", "--save-posterior", "/dev/null"],
     "sortsketch: error: /dev/null: not a regular file (a device); refusing to replace it"),
    (["repair", "neck", "{tmp}/tapped.jsonl", "--method", "search", "--save-posterior",
      "{tmp}/p.npz"],
     "sortsketch: error: saving a posterior needs --method bayes"),
    (["repair", "{tmp}/big.sks", "{tmp}/big.csv", "--algorithm", "exhaustive"],
     "sortsketch: error: big: the hole grid has 1.04e+08 points (101 x 101 x 101 x 101), more "
     "than the exhaustive budget of 300000 (--max-grid); use --algorithm auto or coordinate, "
     "or raise --max-grid (at most 20000000)"),
    (["repair", "neck", "{tmp}/empty.jsonl"],
     "sortsketch: error: {tmp}/empty.jsonl: the trace has no ticks; there is nothing to repair "
     "on"),
    (["apply", "neck", "--holes", "{tmp}/deep.json"],
     "{tmp}/deep.json:1: error: invalid JSON: nested deeper than 64 levels of arrays and "
     "objects"),
    (["repair", "neck", "{tmp}/r.jsonl", "--target", "{tmp}/r.jsonl", "--target",
      "{tmp}/r.jsonl"],
     "sortsketch: error: give --target once per INPUT (1 inputs, 2 target files)"),
]


@pytest.fixture
def tmp(tmp_path: Path) -> Path:
    # 30 s of the neck exercise with the initial holes: the simulated user taps 4 times
    assert main(["run", "neck", "--fast", "--duration", "30", "--record", str(tmp_path)]) == 0
    (recorded,) = tmp_path.glob("*.jsonl")
    recorded.rename(tmp_path / "tapped.jsonl")
    lines = (tmp_path / "tapped.jsonl").read_text().splitlines()
    assert sum('Tapped"' in line for line in lines) == 4
    (tmp_path / "r.jsonl").write_text("\n".join(lines[:40]) + "\n")
    (tmp_path / "empty.jsonl").write_text(lines[0] + "\n")
    (tmp_path / "h.json").write_text('{"minTiltAngle": 30}')
    (tmp_path / "deep.json").write_text("[" * 100 + "]" * 100)
    (tmp_path / "big.sks").write_text(BIG)
    (tmp_path / "big.csv").write_text("x,state\n1,a\n500,b\n")
    return tmp_path


def _listing(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.is_file()}


@pytest.mark.parametrize(("argv", "message"), CASES, ids=[" ".join(a[:3]) for a, _ in CASES])
def test_a_bad_command_line_is_one_line_and_exit_2_and_touches_nothing(
    tmp: Path, capsys: pytest.CaptureFixture[str], argv: list[str], message: str
) -> None:
    before = _listing(tmp)
    code = main([a.replace("{tmp}", str(tmp)) for a in argv])
    out, err = capsys.readouterr()
    assert (code, out, err) == (2, "", message.replace("{tmp}", str(tmp)) + "\n")
    assert _listing(tmp) == before
    assert not Path("/dev/null").is_file()


def test_check_warns_about_a_grid_repair_will_search_instead_of_enumerating(
    tmp: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["check", str(tmp / "big.sks")]) == 0
    _, err = capsys.readouterr()
    assert err == (
        f"sortsketch: warning: {tmp}/big.sks: the hole grid has 1.04e+08 points, more than "
        "repair enumerates by default (300000); it will search for a local optimum "
        "(--algorithm coordinate), or raise --max-grid\n"
    )


def test_two_concurrent_repairs_of_one_posterior_both_count(tmp: Path) -> None:
    posterior = tmp / "p.npz"
    argv = [sys.executable, "-m", "sortsketch.cli", "repair", "neck", str(tmp / "tapped.jsonl"),
            "--save-posterior", str(posterior)]
    first = [*argv, "--prior", str(posterior)]
    assert subprocess.run(argv, capture_output=True, timeout=120).returncode == 0
    procs = [subprocess.Popen(first, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
             for _ in range(2)]
    results = [p.communicate(timeout=300) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], results
    assert len(load_posterior(posterior).history) == 3  # the first repair and both of these
    assert [f for f in os.listdir(tmp) if f.endswith(".tmp")] == []
