"""The ``sortsketch`` command line: ``check``, ``trace`` and ``correct``.

Most tests call ``main([...])`` in-process and read stdout/stderr with capsys;
a few run the real console entry (``python -m sortsketch.cli``) in a
subprocess to pin the exit status and that no traceback reaches the user.
Every user error is one line on stderr and exit status 2.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from sortsketch.cli import main

SKETCH = """\
program toggle;
tick 100;
states "idle", "on";
input level: number;
input tap: event;
input back: event;
feedback back: back;
feedback tap: next;
hole threshold ~ uniform(0, 10, step=1) = 5;
hole fast ~ bernoulli(0.5);
transition {
  if (curState == "idle" && (tap || level > threshold)) { return "on"; }
  if (curState == "on" && back) { return "idle"; }
}
"""

# t     0    100  200  300  400  500
# level 0    7    0    0    0    0
# back                 1
# tap                            1
# state idle on   on   idle idle on      (threshold 5)
# state idle idle idle idle idle on      (threshold 8: 7 is not above it)
INPUT = """\
t,level,tap,back
0,0,0,0
100,7,0,0
200,0,0,0
300,0,0,1
400,0,0,0
500,0,1,0
"""
STATES = ["idle", "on", "on", "idle", "idle", "on"]


@pytest.fixture
def files(tmp_path: Path) -> tuple[str, str]:
    sketch = tmp_path / "toggle.sks"
    sketch.write_text(SKETCH, encoding="utf-8")
    data = tmp_path / "input.csv"
    data.write_text(INPUT, encoding="utf-8")
    return str(sketch), str(data)


def run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = main(argv)
    out, err = capsys.readouterr()
    return code, out, err


def one_error(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    """Run a command that must fail: exit 2, nothing on stdout, one line on stderr."""
    code, out, err = run(argv, capsys)
    assert (code, out) == (2, "")
    assert err.endswith("\n") and err.count("\n") == 1, err
    return err.rstrip("\n")


def timeline(states: list[str]) -> str:
    return "".join(f"{t * 100},{s}\n" for t, s in enumerate(states))


# check ---------------------------------------------------------------------------


def test_check_prints_a_one_line_summary(
    files: tuple[str, str], capsys: pytest.CaptureFixture[str]
) -> None:
    sketch, _ = files
    code, out, err = run(["check", sketch], capsys)
    assert (code, err) == (0, "")
    assert out == (
        f"{sketch}: ok: program toggle, 2 states, 3 inputs, 2 holes "
        "[threshold=5 (11 values), fast=false (2 values)], grid 22 points, tick 100 ms\n"
    )


def test_check_finds_a_bundled_sketch_by_name(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run(["check", "neck"], capsys)
    assert code == 0
    assert out.startswith(
        "neck.sks: ok: program neck, 7 states, 3 inputs, 3 holes [minTiltAngle=40"
    )


def test_check_reports_every_error_with_source_and_caret(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "bad.sks"
    bad.write_text('states "a";\nvar v = 0;\ntransition { v = true; say(1); }\n', encoding="utf-8")
    code, out, err = run(["check", str(bad)], capsys)
    assert (code, out) == (2, "")
    line = "transition { v = true; say(1); }"
    assert err == (
        f"{bad}:3:18: error: cannot assign a bool to var 'v' of type number\n{line}\n"
        + " " * 17
        + "^\n"
        + f"{bad}:3:24: error: call to undeclared output 'say'\n{line}\n"
        + " " * 23
        + "^\n"
    )


def test_check_of_a_syntax_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "syntax.sks"
    bad.write_text('states "a"\ntransition {}\n', encoding="utf-8")
    code, _, err = run(["check", str(bad)], capsys)
    assert code == 2
    assert err == (
        f"{bad}:2:1: error: unexpected 'transition', expected one of ',', ';'\ntransition {{}}\n^\n"
    )


def test_check_of_a_missing_sketch(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    missing = tmp_path / "missing.sks"
    assert one_error(["check", str(missing)], capsys) == (
        f"sortsketch: error: {missing}: no such sketch file"
    )
    assert one_error(["check", "nosuch"], capsys).startswith(
        "sortsketch: error: nosuch: no such sketch file or bundled sketch (bundled: "
    )


# trace ---------------------------------------------------------------------------


def test_trace_prints_time_and_state_per_tick(
    files: tuple[str, str], capsys: pytest.CaptureFixture[str]
) -> None:
    code, out, err = run(["trace", *files], capsys)
    assert (code, err) == (0, "")
    assert out == timeline(STATES)


def test_trace_json(files: tuple[str, str], capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run(["trace", *files, "--json"], capsys)
    assert code == 0 and out.count("\n") == 1
    assert json.loads(out) == {
        "tick_ms": 100,
        "holes": {"threshold": 5, "fast": False},
        "states": STATES,
    }


def test_trace_set_overrides_a_hole(
    files: tuple[str, str], capsys: pytest.CaptureFixture[str]
) -> None:
    code, out, _ = run(["trace", *files, "--set", "threshold=8", "--json"], capsys)
    assert code == 0
    result = json.loads(out)
    assert result["holes"] == {"threshold": 8, "fast": False}
    assert result["states"] == ["idle", "idle", "idle", "idle", "idle", "on"]
    # a value off the grid but inside the range is allowed
    code, out, _ = run(["trace", *files, "--set", "threshold=6.5", "--set", "fast=true"], capsys)
    assert code == 0 and out == timeline(STATES)


@pytest.mark.parametrize(
    ("flag", "message"),
    [
        ("nope=1", "sortsketch: error: unknown hole 'nope' (holes: threshold, fast)"),
        ("fast=1", "sortsketch: error: hole 'fast' takes true or false, not '1'"),
        ("threshold=yes", "sortsketch: error: hole 'threshold' takes a number, not 'yes'"),
        (
            "threshold=11",
            "sortsketch: error: value 11 for hole 'threshold' is outside its range [0, 10]",
        ),
        ("threshold", "sortsketch: error: --set takes NAME=VALUE, not 'threshold'"),
    ],
)
def test_trace_rejects_a_bad_set_in_one_line(
    files: tuple[str, str], capsys: pytest.CaptureFixture[str], flag: str, message: str
) -> None:
    assert one_error(["trace", *files, "--set", flag], capsys) == message


def test_trace_of_a_missing_input_file(
    files: tuple[str, str], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    sketch, _ = files
    missing = tmp_path / "none.csv"
    assert one_error(["trace", sketch, str(missing)], capsys) == (
        f"sortsketch: error: {missing}: no such file"
    )


def test_trace_of_an_input_lacking_a_column(
    files: tuple[str, str], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    sketch, _ = files
    partial = tmp_path / "partial.csv"
    partial.write_text("level,tap\n0,0\n", encoding="utf-8")
    assert one_error(["trace", sketch, str(partial)], capsys) == (
        f"{partial}:1: error: missing column 'back' (event input of the sketch)"
    )


def test_trace_of_a_malformed_cell(
    files: tuple[str, str], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    sketch, _ = files
    bad = tmp_path / "bad.csv"
    bad.write_text("level,tap,back\n0,0,0\nloud,0,0\n", encoding="utf-8")
    assert one_error(["trace", sketch, str(bad)], capsys) == (
        f"{bad}:3: error: column level: 'loud' is not a number"
    )


def test_trace_of_a_sketch_failing_at_run_time(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    sketch = tmp_path / "index.sks"
    sketch.write_text(
        'states "a";\nconst L = [1];\ninput i: number;\noutput o: number;\ntransition { o(L[i]); }\n',
        encoding="utf-8",
    )
    data = tmp_path / "i.csv"
    data.write_text("i\n0\n1\n", encoding="utf-8")
    assert one_error(["trace", str(sketch), str(data)], capsys) == (
        f"{sketch}:5:17: error: at tick 1: list index 1 is not a whole number in 0..0"
    )


def test_a_bad_flag_is_one_line(files: tuple[str, str], capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["trace", *files, "--bogus"]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err == "sortsketch: error: unrecognized arguments: --bogus (see --help)\n"


# correct -------------------------------------------------------------------------

# Implicit correction of STATES (Alg. 1), feedback back on t=3, next (tap) on t=5:
# t          0    1    2    3    4    5
# O          idle on   on   idle idle on
# W=2        idle idle idle on   on   on    back: run 1..2 -> idle; next: 3..4 -> on
# W=1        idle idle idle idle on   on    next reaches back one tick
CORRECTED_W2 = ["idle", "idle", "idle", "on", "on", "on"]
CORRECTED_W1 = ["idle", "idle", "idle", "idle", "on", "on"]


def test_correct_rewrites_the_sketchs_own_trace(
    files: tuple[str, str], capsys: pytest.CaptureFixture[str]
) -> None:
    code, out, _ = run(["correct", *files, "--window-ms", "200"], capsys)
    assert code == 0 and out == timeline(CORRECTED_W2)
    code, out, _ = run(["correct", *files, "--window-ms", "100", "--json"], capsys)
    assert code == 0
    assert json.loads(out) == {"tick_ms": 100, "states": STATES, "corrected": CORRECTED_W1}


def test_correct_uses_the_recorded_state_column(
    tmp_path: Path, files: tuple[str, str], capsys: pytest.CaptureFixture[str]
) -> None:
    # recorded: idle idle on idle idle idle; back on t=3 undoes the run of "on" (t=2);
    # t=5 has a tap but no change of state, so nothing happens there.
    sketch, _ = files
    recorded = ["idle", "idle", "on", "idle", "idle", "idle"]
    rows = INPUT.splitlines()
    table = [rows[0] + ",state"] + [f"{r},{s}" for r, s in zip(rows[1:], recorded, strict=True)]
    data = tmp_path / "recorded.csv"
    data.write_text("\n".join(table) + "\n", encoding="utf-8")
    code, out, _ = run(["correct", sketch, str(data), "--window-ms", "200", "--json"], capsys)
    assert code == 0
    assert json.loads(out) == {"tick_ms": 100, "states": recorded, "corrected": ["idle"] * 6}


def test_correct_applies_a_corrections_file_on_top(
    tmp_path: Path, files: tuple[str, str], capsys: pytest.CaptureFixture[str]
) -> None:
    fixes = tmp_path / "fixes.json"
    fixes.write_text('[{"from_ms": 0, "to_ms": 200, "state": "on"}]\n', encoding="utf-8")
    argv = ["correct", *files, "--window-ms", "200", "--corrections", str(fixes)]
    code, out, _ = run(argv, capsys)
    assert code == 0 and out == timeline(["on", "on", *CORRECTED_W2[2:]])


def test_correct_rejects_bad_corrections_and_windows(
    tmp_path: Path, files: tuple[str, str], capsys: pytest.CaptureFixture[str]
) -> None:
    fixes = tmp_path / "fixes.json"
    fixes.write_text('[{"from_ms": 0, "to_ms": 200, "state": "off"}]\n', encoding="utf-8")
    assert one_error(["correct", *files, "--corrections", str(fixes)], capsys) == (
        "sortsketch: error: correction 0 (0-200 ms): unknown state 'off' "
        "(the program's states: idle, on)"
    )
    assert one_error(["correct", *files, "--window-ms", "-5"], capsys) == (
        "sortsketch correct: error: argument --window-ms: -5 is outside [0, 3600000] (see --help)"
    )


def test_correct_rejects_a_recorded_state_the_sketch_lacks(
    tmp_path: Path, files: tuple[str, str], capsys: pytest.CaptureFixture[str]
) -> None:
    sketch, _ = files
    data = tmp_path / "odd.csv"
    data.write_text("level,tap,back,state\n0,0,0,idle\n0,0,0,dancing\n", encoding="utf-8")
    assert one_error(["correct", sketch, str(data)], capsys) == (
        f'sortsketch: error: {data}: recorded state "dancing" is not a state of toggle (states: idle, on)'
    )


# the real console entry ------------------------------------------------------------


def cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "sortsketch.cli", *args],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )


def test_subprocess_check_and_trace_succeed(files: tuple[str, str]) -> None:
    sketch, data = files
    done = cli("check", sketch)
    assert (done.returncode, done.stderr) == (0, "")
    assert done.stdout.startswith(f"{sketch}: ok: program toggle,") and done.stdout.count("\n") == 1
    done = cli("trace", sketch, data)
    assert (done.returncode, done.stdout, done.stderr) == (0, timeline(STATES), "")


def test_subprocess_errors_exit_2_in_one_line_without_a_traceback(
    files: tuple[str, str], tmp_path: Path
) -> None:
    sketch, data = files
    for args in (
        ("trace", sketch, data, "--set", "threshold=99"),
        ("trace", sketch, str(tmp_path / "absent.csv")),
        ("correct", sketch, data, "--corrections", str(tmp_path / "absent.json")),
    ):
        done = cli(*args)
        assert done.returncode == 2, args
        assert done.stdout == ""
        assert "Traceback" not in done.stderr
        assert done.stderr.count("\n") == 1 and "error:" in done.stderr, done.stderr
