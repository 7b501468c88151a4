"""Golden traces of the three bundled sketches on small hand-made CSV inputs.

Each test writes a tick table, loads it the way the CLI does (``load_trace``),
runs the scalar interpreter under holes chosen to make the windows short, and
compares the state per tick with a table worked out by hand from the sketch.
The windows are k = floor(d / 100 + 0.5) ticks; ``debounce`` needs its
condition on ticks t-k .. t and is false while t < k.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from sortsketch.engine.interpreter import TraceResult, run_trace
from sortsketch.language import Program, bundled_sketches, load
from sortsketch.traces import load_trace


def run_csv(
    tmp_path: Path, program: Program, columns: dict[str, list[Any]], holes: dict[str, Any]
) -> TraceResult:
    """Write ``columns`` as a tick table (with a ``t`` column), load it and run ``program``."""
    names = list(columns)
    n_ticks = len(columns[names[0]])
    lines = [",".join(["t", *names])]
    for t in range(n_ticks):
        lines.append(",".join([str(t * 100), *(str(columns[n][t]) for n in names)]))
    path = tmp_path / "input.csv"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    trace = load_trace(path, program.inputs, program.tick_ms)
    assert trace.n_ticks == n_ticks
    return run_trace(program, trace.inputs, trace.n_ticks, holes)


def said(result: TraceResult, output: str = "say") -> list[tuple[int, Any]]:
    return [(t, v) for t, name, v in result.outputs if name == output]


def test_the_bundled_sketches_are_the_papers_three() -> None:
    assert {"neck", "qa", "storytelling"} <= set(bundled_sketches())
    for name in ("neck", "qa", "storytelling"):
        program = load(name)
        assert program.name == name
        assert program.tick_ms == 100
        assert [kind for _, kind in program.feedback] == ["back", "next"]


# storytelling -------------------------------------------------------------------

STORY_HOLES = {
    "maxEngagedAngle": 20.0,
    "engagedWindow": 200.0,  # k = 2
    "minSpeakingLevel": -40.0,
    "speakingWindow": 200.0,  # k = 2
    "useAvgOp": False,
}


def story_columns(n: int, **overrides: list[Any]) -> dict[str, list[Any]]:
    columns: dict[str, list[Any]] = {
        "faceYawAngle": [0] * n,
        "voiceLevel": [-60] * n,
        "sayFinished": [0] * n,
        "goBackTapped": [0] * n,
        "nextTapped": [0] * n,
    }
    columns.update(overrides)
    return columns


def test_storytelling_pauses_when_the_user_looks_away_and_resumes_when_they_look_back(
    tmp_path: Path,
) -> None:
    # t    0    1    2    3    4    5    6    7    8    9
    # yaw  0    0    0    45   45   45   0    0    0    0
    # done      1
    # away                          ^ 3..5 all >= 20
    # look                                         ^ 6..8 all < 20, quiet
    # st   read read read read read wait wait wait read read
    program = load("storytelling")
    yaw = [0, 0, 0, 45, 45, 45, 0, 0, 0, 0]
    done = [0, 1, 0, 0, 0, 0, 0, 0, 0, 0]
    result = run_csv(
        tmp_path, program, story_columns(10, faceYawAngle=yaw, sayFinished=done), STORY_HOLES
    )
    assert result.states == ["read"] * 5 + ["wait"] * 3 + ["read"] * 2
    story = program.consts["story"]
    assert isinstance(story, tuple)
    assert result.init_outputs == (
        ("buttons", "Go back,Next"),
        ("show", "Story time"),
        ("say", story[0]),
    )
    # the finished sentence advances the line; resuming repeats the current line
    assert said(result) == [(1, story[1]), (8, story[1])]
    assert said(result, "show") == [(5, "Paused"), (8, "Story time")]


def test_storytelling_pauses_while_the_user_speaks(tmp_path: Path) -> None:
    # t      0    1    2    3    4    5    6    7    8    9
    # voice  -60  -60  -60  -20  -20  -20  -60  -60  -60  -60
    # st     read read read read read wait wait wait read read
    program = load("storytelling")
    voice = [-60, -60, -60, -20, -20, -20, -60, -60, -60, -60]
    result = run_csv(tmp_path, program, story_columns(10, voiceLevel=voice), STORY_HOLES)
    assert result.states == ["read"] * 5 + ["wait"] * 3 + ["read"] * 2


def test_storytelling_go_back_and_next_toggle_the_pause(tmp_path: Path) -> None:
    # The user looks away throughout, so the robot pauses at t=2 on its own.
    # t     0    1    2    3    4    5
    # back                      1
    # st    read read wait wait read wait   (read again, still looking away)
    program = load("storytelling")
    back = [0, 0, 0, 0, 1, 0]
    columns = story_columns(6, faceYawAngle=[45] * 6, goBackTapped=back)
    result = run_csv(tmp_path, program, columns, STORY_HOLES)
    assert result.states == ["read", "read", "wait", "wait", "read", "wait"]
    # An engaged user; Next pauses at t=3 and engagement resumes at once.
    # t     0    1    2    3    4    5
    # next            1
    # st    read read read wait read read
    nxt = [0, 0, 0, 1, 0, 0]
    result = run_csv(tmp_path, program, story_columns(6, nextTapped=nxt), STORY_HOLES)
    assert result.states == ["read", "read", "read", "wait", "read", "read"]


def test_storytelling_stops_after_the_last_sentence(tmp_path: Path) -> None:
    # sayFinished on t=0..5 advances line 1..6; line 6 >= storyLength stops.
    # t    0    1    2    3    4    5    6
    # st   read read read read read stop stop
    program = load("storytelling")
    done = [1, 1, 1, 1, 1, 1, 0]
    result = run_csv(tmp_path, program, story_columns(7, sayFinished=done), STORY_HOLES)
    assert result.states == ["read"] * 5 + ["stop"] * 2
    story = program.consts["story"]
    assert isinstance(story, tuple)
    assert said(result) == [(t, story[t + 1]) for t in range(5)]
    assert said(result, "buttons") == [(5, "")]


def test_storytelling_with_the_average_operator_reacts_to_the_mean_angle(tmp_path: Path) -> None:
    # average(|yaw|, 200) over ticks t-2..t against 20: one glance at 70 degrees
    # t     0    1    2    3    4    5
    # yaw   0    0    70   0    0    0
    # mean  0    0    23.3 23.3 23.3 0
    # st    read read wait wait wait read     (debounce would never pause)
    program = load("storytelling")
    yaw = [0, 0, 70, 0, 0, 0]
    avg = run_csv(
        tmp_path, program, story_columns(6, faceYawAngle=yaw), {**STORY_HOLES, "useAvgOp": True}
    )
    assert avg.states == ["read", "read", "wait", "wait", "wait", "read"]
    deb = run_csv(tmp_path, program, story_columns(6, faceYawAngle=yaw), STORY_HOLES)
    assert deb.states == ["read"] * 6


# neck ---------------------------------------------------------------------------

NECK_HOLES = {"minTiltAngle": 20.0, "tiltWindow": 200.0, "useAvgOp": False}


def neck_columns(n: int, **overrides: list[Any]) -> dict[str, list[Any]]:
    columns: dict[str, list[Any]] = {
        "headTiltAngle": [0] * n,
        "goBackTapped": [0] * n,
        "nextTapped": [0] * n,
    }
    columns.update(overrides)
    return columns


def test_neck_advances_on_a_tilt_held_for_the_window(tmp_path: Path) -> None:
    # t      0     1     2     3      4      5      6      7     8
    # angle  0     -30   -30   -30    0      30     30     30    30
    # left                     ^ 1..3 all < -20
    # right                                                ^ 5..7 all > 20
    # st     left1 left1 left1 right1 right1 right1 right1 left2 left2
    program = load("neck")
    angle = [0, -30, -30, -30, 0, 30, 30, 30, 30]
    result = run_csv(tmp_path, program, neck_columns(9, headTiltAngle=angle), NECK_HOLES)
    assert result.states == ["left1"] * 3 + ["right1"] * 4 + ["left2"] * 2
    assert said(result, "gesture") == [(3, "tilt_right"), (7, "tilt_left")]


def test_neck_a_tilt_the_wrong_way_does_not_advance(tmp_path: Path) -> None:
    program = load("neck")
    angle = [30] * 6
    result = run_csv(tmp_path, program, neck_columns(6, headTiltAngle=angle), NECK_HOLES)
    assert result.states == ["left1"] * 6


def test_neck_with_the_average_operator_advances_on_a_short_deep_tilt(tmp_path: Path) -> None:
    # t      0     1      2      3
    # angle  0     -70    0      0
    # mean   0     -35    -23.3  -23.3   (ticks t-2..t)
    # st     left1 right1 right1 right1   (debounce: left1 throughout)
    program = load("neck")
    angle = [0, -70, 0, 0]
    holes = {**NECK_HOLES, "useAvgOp": True}
    result = run_csv(tmp_path, program, neck_columns(4, headTiltAngle=angle), holes)
    assert result.states == ["left1", "right1", "right1", "right1"]
    result = run_csv(tmp_path, program, neck_columns(4, headTiltAngle=angle), NECK_HOLES)
    assert result.states == ["left1"] * 4


def test_neck_go_back_and_next(tmp_path: Path) -> None:
    # t     0      1      2      3      4
    # next  1             1      1
    # back         1                    1
    # st    right1 left1  right1 left2  right1
    program = load("neck")
    columns = neck_columns(5, nextTapped=[1, 0, 1, 1, 0], goBackTapped=[0, 1, 0, 0, 1])
    result = run_csv(tmp_path, program, columns, NECK_HOLES)
    assert result.states == ["right1", "left1", "right1", "left2", "right1"]


def test_neck_next_six_times_is_done_and_go_back_leaves_done(tmp_path: Path) -> None:
    program = load("neck")
    columns = neck_columns(7, nextTapped=[1, 1, 1, 1, 1, 1, 0], goBackTapped=[0] * 6 + [1])
    result = run_csv(tmp_path, program, columns, NECK_HOLES)
    assert result.states == ["right1", "left2", "right2", "left3", "right3", "done", "right3"]
    assert said(result, "buttons") == [(5, ""), (6, "Go back,Next")]


# Q&A ----------------------------------------------------------------------------

QA_HOLES = {
    "minVoiceLevel": -40.0,
    "voiceWindow": 0.0,  # speaking: this tick louder than -40 dB
    "silenceTimeout": 200.0,  # silent: ticks t-2..t all at or below -40 dB
    "maxEngagedAngle": 15.0,  # looking: |yaw| < 15 this tick
    "engagedWindow": 0.0,
    "minDisengagedAngle": 30.0,  # averted: |yaw| > 30 this tick
    "disengagedTimeout": 0.0,
}


def qa_columns(n: int, **overrides: list[Any]) -> dict[str, list[Any]]:
    columns: dict[str, list[Any]] = {
        "faceYawAngle": [0] * n,
        "voiceLevel": [-60] * n,
        "sayFinished": [0] * n,
        "goBackTapped": [0] * n,
        "nextTapped": [0] * n,
    }
    columns.update(overrides)
    return columns


def test_qa_moves_on_after_an_answer_and_waits_through_gaze_aversion(tmp_path: Path) -> None:
    # t      0  1  2   3   4  5  6  7  8   9  10 11 12
    # voice  -60   -20 -20 -60 ...   -60 -20 -60 ...
    # yaw    0  ...                      45 45 45 0
    # done   1
    # silent                   ^ 4..6               ^ 10..12 (at 11 looking away)
    # st     q1 q1 q1  q1  q1 q1 q2 q2 q2  q2 q2 q2 q3
    program = load("qa")
    voice = [-60, -60, -20, -20, -60, -60, -60, -60, -20, -60, -60, -60, -60]
    yaw = [0] * 9 + [45, 45, 45, 0]
    done = [1] + [0] * 12
    columns = qa_columns(13, voiceLevel=voice, faceYawAngle=yaw, sayFinished=done)
    result = run_csv(tmp_path, program, columns, QA_HOLES)
    assert result.states == ["q1"] * 6 + ["q2"] * 6 + ["q3"]
    questions = program.consts["questions"]
    assert isinstance(questions, tuple)
    assert said(result) == [(0, questions[1]), (6, questions[2]), (12, questions[3])]


def test_qa_silence_without_an_answer_does_not_move_on(tmp_path: Path) -> None:
    program = load("qa")
    result = run_csv(tmp_path, program, qa_columns(8, sayFinished=[1] + [0] * 7), QA_HOLES)
    assert result.states == ["q1"] * 8


def test_qa_go_back_and_next(tmp_path: Path) -> None:
    # t     0  1  2  3     4     5  6  7  8  9  10  11
    # next  1  1           .     1  1  1  1  1  1
    # back        1  1                              1
    # st    q1 q2 q1 greet greet q1 q2 q3 q4 q5 end end
    program = load("qa")
    nxt = [1, 1, 0, 0, 0, 1, 1, 1, 1, 1, 1, 0]
    back = [0, 0, 1, 1, 0, 0, 0, 0, 0, 0, 0, 1]
    result = run_csv(tmp_path, program, qa_columns(12, nextTapped=nxt, goBackTapped=back), QA_HOLES)
    assert result.states == [
        "q1", "q2", "q1", "greet", "greet", "q1", "q2", "q3", "q4", "q5", "end", "end",
    ]  # fmt: skip
    assert said(result, "buttons") == [(10, "")]


@pytest.mark.parametrize("name", ["storytelling", "neck", "qa"])
def test_each_sketch_runs_at_its_initial_holes_on_idle_input(tmp_path: Path, name: str) -> None:
    program = load(name)
    columns = {n: [0] * 30 for n in program.inputs}
    result = run_csv(tmp_path, program, columns, {})
    assert len(result.states) == 30
    assert set(result.states) <= set(program.states)
    assert result.states[0] == program.states[0]
