"""Tests of the bundled ``neck-reference`` sketch: the paper authors' JS neck exercise.

The headline test reproduces the reference implementation's repair example
(``examples/repair/main.js`` of mjyc/interactive-program-repair) on the real
session ``recorded.json``: import it, remove the Next / Go back / Done taps,
search the 3564-point grid for the holes whose state trace best overlaps the
recorded one. The reference found minLevel -25, maxLevel -10,
inactiveTimeout 1000, useFaceAngle true, flipSign false at overlap 0.880; the
overlap is checked both our way (every tick of the recording) and the
reference's way (:func:`reference_overlap`).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from sortsketch.cli import main
from sortsketch.engine.interpreter import run_trace
from sortsketch.engine.vectorized import VectorizedEngine
from sortsketch.interop.jsimport import import_js_file
from sortsketch.language import Program, load
from sortsketch.repair.corrections import overlap
from sortsketch.traces import load_trace

# A copy of /work/shared/reference-js/recorded.json (MIT, see the LICENSE.md next to it).
RECORDED = Path(__file__).parent / "data" / "traces" / "reference-js" / "recorded.json"
TAPS = ("nextTapped", "goBackTapped", "doneTapped")
REFERENCE_HOLES: dict[str, float | bool] = {
    "minLevel": -25,
    "maxLevel": -10,
    "inactiveTimeout": 1000,
    "useFaceAngle": True,
    "flipSign": False,
}


@pytest.fixture(scope="module")
def program() -> Program:
    return load("neck-reference")


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("neck-reference") / "recorded.jsonl"
    assert main(["import-js", str(RECORDED), "--out", str(out)]) == 0
    return out


def run_json(argv: list[str], capsys: pytest.CaptureFixture[str]) -> dict[str, object]:
    capsys.readouterr()
    assert main([*argv, "--json"]) == 0
    result: dict[str, object] = json.loads(capsys.readouterr().out)
    return result


def recorded_states(program: Program, recording: Path) -> list[str]:
    trace = load_trace(recording, program.inputs, program.tick_ms)
    assert trace.states is not None
    return list(trace.states)


def changes(states: list[str]) -> list[int]:
    """Ticks where the state differs from the tick before."""
    return [t for t in range(1, len(states)) if states[t] != states[t - 1]]


def reference_overlap(target: list[str], states: list[str]) -> float:
    """The reference's ``computeOverlap`` score, on tick traces (100 ms bins).

    The reference compares the two traces only up to the later of their last
    state changes, and its binning drops the bin of that last change; the
    recording's quiet tail in S7 is not scored.
    """
    end = max([0, *changes(target), *changes(states)])
    return sum(a == b for a, b in zip(target[:end], states[:end], strict=True)) / end


def run_states(
    program: Program, inputs: dict[str, np.ndarray], **holes: float | bool
) -> list[str]:
    n_ticks = len(next(iter(inputs.values())))
    return run_trace(program, inputs, n_ticks, program.bind(holes)).states


def scripted(face: list[float], **taps: list[int]) -> dict[str, np.ndarray]:
    """Inputs for the sketch: faceAngle per tick, noseAngle NaN, taps at the given ticks."""
    n = len(face)
    inputs = {"faceAngle": np.array(face, dtype=np.float64), "noseAngle": np.full(n, np.nan)}
    for name in ("readyTapped", *TAPS):
        fired = np.zeros(n, dtype=bool)
        fired[taps.get(name, [])] = True
        inputs[name] = fired
    return inputs


def test_the_sketch_checks_and_its_grid_is_the_reference_search_space(
    program: Program, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["check", "neck-reference"]) == 0
    assert "grid 3564 points" in capsys.readouterr().out
    assert program.grid_size == 3564
    grids = {h.name: list(h.grid) for h in program.holes}
    assert grids == {
        "minLevel": list(range(-45, 0, 5)),
        "maxLevel": list(range(-45, 0, 5)),
        "inactiveTimeout": list(range(0, 2001, 200)),
        "useFaceAngle": [False, True],
        "flipSign": [False, True],
    }
    assert program.states == ("S1", "S2", "S3", "S4", "S5", "S6", "S7")


def test_repair_without_the_taps_finds_the_reference_holes(
    program: Program, recording: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    without = [arg for tap in TAPS for arg in ("--without", tap)]
    result = run_json(
        ["repair", "neck-reference", str(recording), "--target", str(recording),
         *without, "--method", "search"],
        capsys,
    )
    assert result["holes"] == REFERENCE_HOLES
    assert result["grid_size"] == 3564
    # 13 of the 153 ticks differ: 140 / 153.
    assert result["overlap"] == [pytest.approx(140 / 153)]
    target = recorded_states(program, recording)
    trace = load_trace(recording, program.inputs, program.tick_ms, without=TAPS)
    states = run_trace(program, trace.inputs, trace.n_ticks, program.bind(REFERENCE_HOLES)).states
    assert overlap(states, target) == pytest.approx(140 / 153)
    # Scored the reference's way: the same 13 misses in 108 bins, its 0.880.
    assert round(reference_overlap(target, states), 3) == 0.880
    # The detector alone advances at 1.9, 3.5, 6.0, 7.6, 9.6, 10.8 s (the taps
    # came at 2.0, 4.1, 5.8, 7.6, 9.3, 10.7 s).
    assert changes(states) == [19, 35, 60, 76, 96, 108]
    assert changes(target) == [20, 41, 58, 76, 93, 107]


def test_the_reference_holes_are_the_only_best_grid_point(
    program: Program, recording: Path
) -> None:
    trace = load_trace(recording, program.inputs, program.tick_ms, without=TAPS)
    target = recorded_states(program, recording)
    scores = VectorizedEngine(program).run(trace.inputs, trace.n_ticks).overlap(target)
    best = np.flatnonzero(scores == scores.max())
    assert best.size == 1
    assert np.sort(scores)[-2] < scores.max() - 0.5 / trace.n_ticks


def test_trace_with_the_taps_kept_replays_the_recorded_states(
    program: Program, recording: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    target = recorded_states(program, recording)
    # The session ran with levels at -/+ Number.MAX_VALUE: a silent detector.
    # In the grid, maxLevel -45 with faceAngle makes every sample class +1, so
    # the detector never returns to 0 and only the taps move the state.
    silent = run_json(
        ["trace", "neck-reference", str(recording), "--set", "minLevel=-45",
         "--set", "maxLevel=-45"],
        capsys,
    )
    assert overlap(silent["states"], target) == 1.0  # type: ignore[arg-type]
    # With the repaired holes the detector and the taps both advance: the
    # robot runs ahead of the recording.
    repaired = run_json(
        ["trace", "neck-reference", str(recording)]
        + [arg for k, v in REFERENCE_HOLES.items()
           for arg in ("--set", f"{k}={str(v).lower()}")],
        capsys,
    )
    assert round(overlap(repaired["states"], target), 3) == 0.425  # type: ignore[arg-type]


# The scripted tests below use minLevel -25 and maxLevel -5: face angles of
# -30 are class -1 (left), -15 class 0 (neutral), 10 class +1 (right).
LEFT, NEUTRAL, RIGHT = -30.0, -15.0, 10.0
LEVELS: dict[str, float | bool] = {"minLevel": -25, "maxLevel": -5}


def test_a_tilt_counts_only_after_it_held_for_the_inactive_timeout(program: Program) -> None:
    # tick:   0  1  2  3  4  5  6
    # class:  0  -1 -1 0  -1 -1 -1
    # held:   .  .  .  .  .  .  yes    (200 ms: k = 2, ticks 4..6)
    face = [NEUTRAL, LEFT, LEFT, NEUTRAL, LEFT, LEFT, LEFT]
    states = run_states(program, scripted(face, readyTapped=[0]), **LEVELS, inactiveTimeout=200)
    assert states == ["S1", "S1", "S1", "S1", "S1", "S1", "S2"]


def test_nothing_moves_before_im_ready(program: Program) -> None:
    # tick:   0  1  2     3  4  5      6  7
    # class:  -1 -1 -1    -1 0  -1     -1 -1
    # taps:         Next        ready
    # The left tilts of ticks 0 and 5 come before the start (tick 5: the start
    # intent itself moves nothing), Next at tick 2 too; -1 then just holds.
    face = [LEFT] * 4 + [NEUTRAL] + [LEFT] * 3
    inputs = scripted(face, readyTapped=[5], nextTapped=[2])
    assert run_states(program, inputs, **LEVELS, inactiveTimeout=0) == ["S1"] * 8


def test_a_move_from_left_to_right_without_neutral_is_not_an_event(program: Program) -> None:
    # tick:   0  1  2  3  4  5  6  7  8
    # class:  0  -1 -1 +1 +1 -1 0  +1 +1
    # state:  S1 S2 .  .  .  .  .  S3 .    (-1 -> +1 at tick 3 skips 0)
    face = [NEUTRAL, LEFT, LEFT, RIGHT, RIGHT, LEFT, NEUTRAL, RIGHT, RIGHT]
    states = run_states(program, scripted(face, readyTapped=[0]), **LEVELS, inactiveTimeout=0)
    assert states == ["S1", "S2", "S2", "S2", "S2", "S2", "S2", "S3", "S3"]


def test_go_back_mutes_the_detector_until_the_next_tap(program: Program) -> None:
    # tick:   0      1  2     3     4  5     6  7
    # class:  0      -1 0     0     +1 0     -1 0
    # taps:   ready     Next  Back     Next
    # state:  S1     S2 S3    S2    S2 S3    S4 S4   (tick 4's right tilt is muted)
    face = [NEUTRAL, LEFT, NEUTRAL, NEUTRAL, RIGHT, NEUTRAL, LEFT, NEUTRAL]
    inputs = scripted(face, readyTapped=[0], nextTapped=[2, 5], goBackTapped=[3])
    states = run_states(program, inputs, **LEVELS, inactiveTimeout=0)
    assert states == ["S1", "S2", "S3", "S2", "S2", "S3", "S4", "S4"]


def test_done_ends_in_s7_and_go_back_from_there_stays_in_s7(program: Program) -> None:
    # Done at tick 7 is the reference's index 7, which shows no new state; Go
    # back at tick 8 returns to index 6, S7 again; the next Go back goes to S6.
    inputs = scripted([NEUTRAL] * 10, readyTapped=[0], nextTapped=[1, 2, 3, 4, 5, 6],
                      doneTapped=[7], goBackTapped=[8, 9])
    states = run_states(program, inputs, **LEVELS)
    assert states == ["S1", "S2", "S3", "S4", "S5", "S6", "S7", "S7", "S7", "S6"]
    # Without Done, Go back from S7 goes to S6 at once.
    inputs = scripted([NEUTRAL] * 9, readyTapped=[0], nextTapped=[1, 2, 3, 4, 5, 6],
                      goBackTapped=[8])
    assert run_states(program, inputs, **LEVELS)[-2:] == ["S7", "S6"]


def test_the_imported_recording_header_names_this_sketch(recording: Path) -> None:
    header = json.loads(recording.read_text(encoding="utf-8").splitlines()[0])
    assert header["program"] == "neck-reference"
    assert (recording.parent / "again.jsonl").exists() is False
    summary = import_js_file(RECORDED, recording.parent / "again.jsonl")
    assert summary.records_per_stream["nextTapped"] == 6
    assert summary.records_per_stream["doneTapped"] == 1
