"""Replay is exact for everything we write (issue #10): every recording that ``run`` and
``session`` write replays with ``sortsketch replay`` to exit 0, "reproduces the recording
exactly".

The property is checked over the three tasks x 20 seeds x 5 repair iterations (plus one
``run --fast`` per task and seed: 360 recordings), ``run --holes``, ``run --posterior``,
``run`` and ``session --realtime`` on the wall clock, a session killed with ``kill -9``
(then also cut inside its last line), and recordings cut after any line. The sessions of each task run in a process pool
of two: about 70 s of CPU for the three tasks; measured on this project's 2-core machine,
48 s of wall time at a load average of 1-2, 150-170 s at 8-12 (other work beside it).
"""

from __future__ import annotations

import contextlib
import io
import json
import multiprocessing
import os
import signal
import subprocess
import sys
import time
import warnings
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from sortsketch.cli import main
from sortsketch.engine.interpreter import run_trace
from sortsketch.engine.vectorized import VectorizedEngine
from sortsketch.errors import UsageError
from sortsketch.language import compile_source, load
from sortsketch.session import replay
from sortsketch.traces import read_recording

TASKS = ("storytelling", "neck", "qa")
SEEDS = range(20)
ITERATIONS = 5
EXACT = "reproduces the recording exactly"
MAX = 1.7976931348623157e308  # JavaScript's Number.MAX_VALUE, the authors' sentinel
REFERENCE_JS = Path(__file__).parent / "data" / "traces" / "reference-js"


def cli(argv: list[str]) -> tuple[int, str]:
    """``sortsketch ARGV`` in this process: exit status and stdout + stderr."""
    out = io.StringIO()
    with (contextlib.redirect_stdout(out), contextlib.redirect_stderr(out),
          warnings.catch_warnings()):
        warnings.simplefilter("ignore")  # a cut recording's dropped line
        status = main(argv)
    return status, out.getvalue()


def replayed(path: Path) -> tuple[int, str]:
    return cli(["replay", str(path)])


def session_case(task: str, seed: int, folder: str) -> list[tuple[str, int, str, dict]]:
    """One pool job: ``session TASK --seed SEED`` and ``run TASK --fast --seed SEED``,
    then ``replay`` of every file they wrote: ``(file, status, output, holes)`` each."""
    record = Path(folder) / f"{task}-{seed}"
    status, out = cli(["session", task, "--iterations", str(ITERATIONS), "--seed", str(seed),
                       "--record", str(record)])
    assert status == 0, out
    status, out = cli(["run", task, "--fast", "--seed", str(seed), "--record", str(record)])
    assert status == 0, out
    results = []
    for path in sorted(record.glob("*.jsonl")):
        status, out = replayed(path)
        results.append((path.name, status, out, read_recording(path).header["holes"]))
    return results


@pytest.mark.parametrize("task", TASKS)
def test_every_session_and_fast_run_recording_replays_exactly(task: str, tmp_path: Path) -> None:
    started = time.perf_counter()
    with ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn")) as pool:
        jobs = [pool.submit(session_case, task, seed, str(tmp_path)) for seed in SEEDS]
        results = [r for job in jobs for r in job.result()]
    seconds = time.perf_counter() - started
    inexact = [(name, out) for name, status, out, _ in results if status != 0 or EXACT not in out]
    assert not inexact, inexact[:3]
    assert len(results) == len(SEEDS) * (ITERATIONS + 1)
    # The later iterations ran with repaired holes, not the sketch's initial ones.
    initial = load(task).initial_holes()
    repaired = [holes for name, _, _, holes in results
                if name.startswith(f"{task}-session") and holes != initial]
    assert len(repaired) >= len(SEEDS)
    print(f"{task}: replayed {len(results)} recordings exactly in {seconds:.1f} s")


def test_a_run_with_repaired_holes_from_a_file_replays_exactly(tmp_path: Path) -> None:
    holes = {"maxEngagedAngle": 25, "engagedWindow": 600, "minSpeakingLevel": -70,
             "useAvgOp": True}
    assert holes != {k: v for k, v in load("storytelling").initial_holes().items() if k in holes}
    (tmp_path / "holes.json").write_text(json.dumps({"holes": holes}))
    for seed in range(3):
        status, out = cli(["run", "storytelling", "--fast", "--seed", str(seed), "--holes",
                           str(tmp_path / "holes.json"), "--record", str(tmp_path / "rec")])
        assert status == 0, out
    paths = sorted((tmp_path / "rec").glob("*.jsonl"))
    assert len(paths) == 3
    for path in paths:
        header = read_recording(path).header
        assert {k: header["holes"][k] for k in holes} == holes
        status, out = replayed(path)
        assert status == 0 and EXACT in out, out


def test_a_run_with_a_saved_posterior_replays_exactly(tmp_path: Path) -> None:
    posterior = tmp_path / "p.npz"
    status, out = cli(["session", "neck", "--iterations", "2", "--seed", "4",
                       "--posterior", str(posterior), "--record", str(tmp_path / "s")])
    assert status == 0, out
    assert posterior.exists()
    status, out = cli(["run", "neck", "--fast", "--seed", "9", "--posterior", str(posterior),
                       "--record", str(tmp_path / "rec")])
    assert status == 0, out
    (path,) = (tmp_path / "rec").glob("*.jsonl")
    status, out = replayed(path)
    assert status == 0 and EXACT in out, out


def test_a_realtime_session_on_the_wall_clock_replays_exactly(tmp_path: Path) -> None:
    status, out = cli(["session", "qa", "--iterations", "2", "--realtime", "--duration", "1",
                       "--screen", "127.0.0.1:0", "--record", str(tmp_path)])
    assert status == 0, out
    paths = sorted(tmp_path.glob("*.jsonl"))
    assert len(paths) == 2
    for path in paths:
        assert read_recording(path).header["clock"] == "real"
        status, out = replayed(path)
        assert status == 0 and EXACT in out, out


def test_a_live_run_on_the_wall_clock_replays_exactly(tmp_path: Path) -> None:
    status, out = cli(["run", "storytelling", "--duration", "1.5", "--screen", "127.0.0.1:0",
                       "--record", str(tmp_path)])
    assert status == 0, out
    (path,) = tmp_path.glob("*.jsonl")
    status, out = replayed(path)
    assert status == 0 and EXACT in out, out


def killed_session(folder: Path) -> list[Path]:
    """The files of a ``session`` killed with SIGKILL while it writes its 3rd recording."""
    command = [sys.executable, "-m", "sortsketch.cli", "session", "storytelling",
               "--iterations", "50", "--record", str(folder)]
    proc = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    third = folder / "storytelling-session-seed0-iter3.jsonl"
    try:
        while time.monotonic() < deadline and not (third.exists() and third.stat().st_size > 20000):
            time.sleep(0.02)
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    assert third.exists(), "the session did not reach its third interaction in 120 s"
    return sorted(folder.glob("*.jsonl"))


def test_a_session_killed_mid_interaction_leaves_recordings_that_replay_exactly(
    tmp_path: Path,
) -> None:
    paths = killed_session(tmp_path / "rec")
    assert len(paths) >= 3
    if len(read_recording(paths[-1]).records) == 0:  # killed just after it began a file
        assert replayed(paths[-1]) == (
            2, f"sortsketch: error: {paths[-1]}: a header and no records: nothing to replay\n"
        )
        paths = paths[:-1]
    for path in paths:
        status, out = replayed(path)
        assert status == 0 and EXACT in out, (path.name, out)
    # The same file cut inside its last line, as a torn write leaves it.
    lines = paths[-1].read_bytes().splitlines(keepends=True)
    torn = tmp_path / "torn.jsonl"
    torn.write_bytes(b"".join(lines[:-1]) + lines[-1][: len(lines[-1]) // 2])
    with pytest.warns(UserWarning, match="dropped"):
        read_recording(torn)
    status, out = replayed(torn)
    assert status == 0 and EXACT in out, out


def test_a_recording_cut_after_any_line_replays_exactly(tmp_path: Path) -> None:
    rng = np.random.default_rng(10)
    for task in TASKS:
        source = tmp_path / task
        status, out = cli(["run", task, "--fast", "--seed", "3", "--duration", "20",
                           "--record", str(source)])
        assert status == 0, out
        (path,) = source.glob("*.jsonl")
        lines = path.read_bytes().splitlines(keepends=True)
        # The first 30 lines (init and tick 0) and 30 cuts at random further on.
        cuts = [*range(2, 32), *rng.choice(np.arange(32, len(lines)), 30, replace=False)]
        for n in cuts:
            cut = tmp_path / f"{task}-cut{n}.jsonl"
            cut.write_bytes(b"".join(lines[:n]) + lines[n][: len(lines[n]) // 2])
            status, out = replayed(cut)
            assert status == 0 and EXACT in out, (task, n, out)


def set_flag(name: str, value: object) -> list[str]:
    """``--set NAME=VALUE`` for a hole value as the header holds it."""
    if isinstance(value, bool):
        text = json.dumps(value)
    elif isinstance(value, (int, float)):
        text = repr(float(value))
    else:
        text = str(value)
    return ["--set", f"{name}={text}"]


def test_set_overrides_only_the_hole_it_names(tmp_path: Path) -> None:
    status, out = cli(["session", "storytelling", "--iterations", "3", "--seed", "2",
                       "--record", str(tmp_path)])
    assert status == 0, out
    path = tmp_path / "storytelling-session-seed2-iter3.jsonl"
    program = load("storytelling")
    holes = read_recording(path).header["holes"]
    initial = program.initial_holes()
    changed = [name for name in holes if holes[name] != initial[name]]
    assert changed, "the repair changed no hole: nothing to check"
    # On this recording the initial holes are another robot, so a --set that put the
    # other holes back to their initial values (issue #10) could not replay exactly.
    assert replay(program, path, initial).states != replay(program, path, holes).states
    status, out = replayed(path)
    assert status == 0 and EXACT in out, out
    status, out = cli(["replay", str(path), *set_flag(changed[0], holes[changed[0]])])
    assert status == 0 and EXACT in out, out
    back = [arg for name in changed for arg in set_flag(name, initial[name])]
    status, out = cli(["replay", str(path), *back])
    assert status == 1 and "first differing tick" in out, out


def test_the_engines_run_the_authors_sentinels_outside_any_range() -> None:
    program = compile_source(
        "states \"quiet\", \"loud\";\n"
        "input voiceLevel: number;\n"
        f"hole minLevel ~ categorical(-{MAX!r}, -40, {MAX!r});\n"
        "hole window ~ uniform(0, 400, step=200) = 200;\n"
        "let speaking = debounce(voiceLevel > minLevel, window);\n"
        "transition {\n"
        "  if (curState == \"quiet\" && speaking) { return \"loud\"; }\n"
        "  if (curState == \"loud\" && !speaking) { return \"quiet\"; }\n"
        "}\n"
    )
    voice = np.array([-50, -30, -30, -30, np.nan, -1e300, 0, 0, 0, -50], dtype=np.float64)
    run = VectorizedEngine(program).run({"voiceLevel": voice}, len(voice))
    # tick:           0  1  2  3  4    5      6  7  8  9
    # voice > -MAX:   y  y  y  y  NaN  y      y  y  y  y   (NaN compares false)
    expected_low = ["loud", "loud", "loud", "loud", "quiet", "loud", "loud", "loud", "loud",
                    "loud"]
    assert run.states_of(0) == expected_low  # minLevel -MAX, window 0
    assert run.states_of(6) == ["quiet"] * 10  # minLevel +MAX: nothing is louder
    for point, (low, window) in enumerate(
        (low, window) for low in (-MAX, -40.0, MAX) for window in (0.0, 200.0, 400.0)
    ):
        scalar = run_trace(program, {"voiceLevel": voice}, len(voice),
                           {"minLevel": low, "window": window})
        assert scalar.states == run.states_of(point), (low, window)


def test_replay_runs_holes_outside_their_range_as_recorded(tmp_path: Path) -> None:
    program = load("neck-reference")
    holes = program.bind_recorded({"minLevel": -MAX, "maxLevel": MAX})
    with pytest.raises(UsageError, match="outside its range"):
        program.bind(holes)
    widened = program.admitting(holes)
    assert widened.bind(holes) == holes
    assert widened.content_hash == program.content_hash
    assert [h.grid for h in widened.holes] == [h.grid for h in program.holes]
    out = tmp_path / "r.jsonl"
    assert cli(["import-js", str(REFERENCE_JS / "recorded.json"), "--out", str(out)])[0] == 0
    result = replay(program, out, holes)
    assert result.states[-1] == "S7"


def test_an_imported_js_session_replays_its_recorded_states_exactly(tmp_path: Path) -> None:
    # recorded.json ran with minLevel/maxLevel at -/+ Number.MAX_VALUE (the header says so):
    # a silent detector, so only the taps move the state; replayed with those holes the
    # states agree on every tick. It holds the authors' output streams (js.setMessage,
    # js.askMultipleChoice), not the sketch's show/buttons: states alone are compared.
    out = tmp_path / "recorded.jsonl"
    assert cli(["import-js", str(REFERENCE_JS / "recorded.json"), "--out", str(out)])[0] == 0
    status, text = cli(["replay", str(out), "neck-reference"])
    assert status == 0, text
    assert text.splitlines()[-2:] == [
        "153 ticks; overlap with the recorded states 1.000",
        "reproduces the recorded states exactly (the recording holds none of the sketch's "
        "outputs (show, buttons) to compare)",
    ]
    assert replayed(out) == (status, text)  # the header names neck-reference itself


def test_an_imported_js_simulation_without_holes_replays_and_reports_its_overlap(
    tmp_path: Path,
) -> None:
    # sim.json records no hole values at all, and the authors' program changes state on
    # its own timers, off the 100 ms grid its poses come on (S2 at 6274.7 ms): with the
    # sketch's initial holes the replay runs, reports its overlap and the first tick that
    # differs, exit 1. (Measured: the JS defaults -15/15/500 ms reach 0.940, and the best of
    # 15960 hole values on a widened grid 0.987; no hole values reproduce it exactly.)
    out = tmp_path / "sim.jsonl"
    assert cli(["import-js", str(REFERENCE_JS / "sim.json"), "--out", str(out)])[0] == 0
    status, text = replayed(out)
    assert status == 1
    assert text.splitlines() == [
        "note: the header records no holes; replayed with the sketch's initial ones",
        "448 ticks; overlap with the recorded states 0.618",
        "first differing tick: 57 (5.7 s): recorded S1, replayed S2",
    ]
