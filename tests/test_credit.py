"""Credit assignment (sortsketch.repair.credit): soft desired traces, the delay posterior,
the delay prior's file, and the pipeline's ``feedback_model="credit"``."""

from __future__ import annotations

import json
import os
from typing import Any

import numpy as np
import pytest

from sortsketch.engine.vectorized import VectorizedEngine
from sortsketch.errors import SortsketchError, UsageError
from sortsketch.language import compile_source
from sortsketch.repair.credit import (
    DelayPrior,
    credit_correction,
    delay_path,
    expected_overlap,
    load_delay_prior,
    observed_delays,
    save_delay_prior,
)
from sortsketch.repair.pipeline import evidence_of, repair

# A ramp x[t] = t; the robot leaves "a" for "b" once x > th, or on a Next tap.
RAMP = """
program ramp;
tick 100;
states "a", "b";
input x: number;
input nextTapped: event;
feedback nextTapped: next;
hole th ~ uniform(0, 29, step=1) = 29;
transition {
  if (curState == "a") { if (x > th || nextTapped) { return "b"; } }
}
"""


def taps(n_ticks: int, *ticks: int) -> np.ndarray:
    row = np.zeros(n_ticks, dtype=bool)
    row[list(ticks)] = True
    return row


def test_a_next_tap_spreads_b_over_the_ticks_before_it_by_the_delay_survival() -> None:
    # Tap at tick 4 (a -> b); delays 0, 1, 2 with probabilities 0.5, 0.3, 0.2.
    # Tick 3 is b iff d >= 1 (0.5), tick 2 iff d >= 2 (0.2), tick 1 never.
    states = ["a", "a", "a", "a", "b", "b"]
    soft = credit_correction(["a", "b"], states, [("next", taps(6, 4))], np.array([0.5, 0.3, 0.2]))
    expected_b = [0.0, 0.0, 0.2, 0.5, 1.0, 1.0]
    assert soft[:, 1].tolist() == pytest.approx(expected_b)
    assert soft.sum(axis=1).tolist() == pytest.approx([1.0] * 6)


def test_the_delay_is_conditioned_on_the_run_the_tap_ended() -> None:
    # The run of "a" before the tap at 3 started at tick 2 (after "c"): only d <= 1 fits,
    # so P(d >= 1 | d <= 1) = 0.3 / 0.8 and tick 1 ("c") is untouched.
    states = ["c", "c", "a", "b"]
    soft = credit_correction(["a", "b", "c"], states, [("next", taps(4, 3))],
                             np.array([0.5, 0.3, 0.2]))
    assert soft[2].tolist() == pytest.approx([1 - 0.375, 0.375, 0.0])
    assert soft[1].tolist() == [0.0, 0.0, 1.0]


def test_a_back_tap_undoes_the_whole_run_as_alg_1_does() -> None:
    states = ["a", "b", "b", "a", "a"]
    soft = credit_correction(["a", "b"], states, [("back", taps(5, 3))], np.array([1.0]))
    assert np.argmax(soft, axis=1).tolist() == [0, 0, 0, 0, 0]


def test_the_marginal_likelihood_by_hand_on_the_ramp() -> None:
    # 8 ticks, tap at 6, delays 0..2 with probabilities 0.5, 0.25, 0.25.
    # Desired b: tick 5 with P(d >= 1) = 0.5, tick 4 with P(d >= 2) = 0.25, ticks 6, 7.
    # Without taps, th makes the trace b from tick th + 1 on. Per th, the expected overlap
    # sums, per tick, the probability of the state the trace holds there.
    program = compile_source(RAMP)
    n = 8
    inputs = {"x": np.arange(n, dtype=np.float64), "nextTapped": taps(n, 6)}
    recorded = ["a"] * 6 + ["b"] * 2
    prior = DelayPrior(100.0, np.array([0.5, 0.25, 0.25]))
    soft = credit_correction(program.states, recorded, [("next", inputs["nextTapped"])],
                             prior.probs)
    p_b = [0, 0, 0, 0, 0.25, 0.5, 1, 1]

    def by_hand(th: int) -> float:
        return sum(p_b[t] if t >= th + 1 else 1 - p_b[t] for t in range(n)) / n

    engine = VectorizedEngine(program)
    scored = {"x": inputs["x"], "nextTapped": np.zeros(n, dtype=bool)}
    got = expected_overlap(engine.run(scored, n), soft)
    for index in range(engine.grid.size):
        th = int(engine.grid.point(index)["th"])  # type: ignore[call-overload]
        assert got[index] == pytest.approx(by_hand(th))
    # The best: b from tick 5 or 6 (th = 4 or 5: tick 5 is b with P = 0.5), 7.25 / 8.
    assert by_hand(4) == pytest.approx(by_hand(5)) == pytest.approx(7.25 / 8)
    assert by_hand(4) > by_hand(3) and by_hand(5) > by_hand(6)


def test_a_tap_with_a_known_delay_moves_the_threshold_to_the_right_place() -> None:
    # The robot (th = 29) never leaves "a" by itself; the person tapped Next at tick 20,
    # 5 ticks after they wanted "b" (a delay prior sure of 5 ticks). Repair must make the
    # program leave "a" at tick 15: x > th first at x = 15, so th = 14.
    program = compile_source(RAMP)
    n = 30
    inputs = {"x": np.arange(n, dtype=np.float64), "nextTapped": taps(n, 20)}
    recorded = ["a"] * 20 + ["b"] * 10
    counts = np.full(41, 1e-9)
    counts[5] = 1.0
    sure = DelayPrior(100.0, counts)
    evidence = evidence_of(program, inputs, n, label="ramp", states=recorded,
                           feedback_model="credit", delays=sure)
    outcome = repair(program, [evidence.example], method="search")
    assert outcome.holes["th"] == 14
    # ... and the delay the repaired program explains the tap with is that 5.
    from sortsketch.engine.interpreter import run_trace

    repaired = run_trace(program, evidence.example.inputs, n, outcome.holes).states
    assert observed_delays(recorded, evidence.feedback, repaired, 40) == [5]
    # With a window of 2 s (20 ticks) the same tap asks for b from tick 0: th = 0 wins
    # on overlap (x > 0 from tick 1): the fixed window over-corrects.
    window = evidence_of(program, inputs, n, label="ramp", states=recorded, window_ms=2000)
    assert repair(program, [window.example], method="search").holes["th"] < 14


def test_the_broad_prior_is_uniform_over_half_a_second_to_four_seconds() -> None:
    prior = DelayPrior.broad(100.0)
    assert (prior.min_ticks, prior.max_ticks) == (5, 40)
    assert prior.probs[:5].tolist() == [0.0] * 5  # nobody taps within 0.5 s
    assert prior.probs[5:].tolist() == pytest.approx([1 / 36] * 36)
    assert prior.median_ms() == 2200.0
    assert prior.counts.sum() == pytest.approx(5.0)  # worth five taps
    updated = prior.updated([20, 20, 20, 20, 20, 20, 20, 20, 20, 20, 99, 2])
    assert updated.taps == 12
    assert updated.median_ms() == 2000.0
    assert updated.counts[40] == pytest.approx(prior.counts[40] + 1)  # past D counts at D
    assert updated.counts[5] == pytest.approx(prior.counts[5] + 1)  # below the floor at it
    assert updated.counts[:5].tolist() == [0.0] * 5
    with pytest.raises(UsageError, match="positive number of ms"):
        DelayPrior.broad(0)


def test_a_tap_sooner_after_the_run_began_than_anyone_taps_asks_for_the_whole_run() -> None:
    # The run of "a" began one tick before the Next tap; no delay of at least the floor
    # (5 ticks) fits in it, so the person wanted "b" before "a" began: all of it is b.
    states = ["c", "c", "a", "b"]
    soft = credit_correction(["a", "b", "c"], states, [("next", taps(4, 3))],
                             DelayPrior.broad(100.0).probs)
    assert soft.tolist() == [[0, 0, 1], [0, 0, 1], [0, 1, 0], [0, 1, 0]]


def test_the_delay_prior_round_trips_through_its_file(tmp_path) -> None:
    path = delay_path(tmp_path / "holes.npz")
    assert path.endswith("holes.npz.delays.json")
    prior = DelayPrior.broad(100.0).updated([3, 7, 7])
    save_delay_prior(path, prior)
    back = load_delay_prior(path, tick_ms=100.0)
    assert back.taps == 3 and back.tick_ms == 100.0
    assert back.counts.tolist() == prior.counts.tolist()
    assert back.median_ms() == prior.median_ms()
    assert sorted(os.listdir(tmp_path)) == ["holes.npz.delays.json"]  # no temporaries left


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("", "not a delay file (invalid JSON"),
        ("[1, 2]", "not a delay file (no \"format\""),
        ('{"format": "sortsketch-delays", "version": 9}', "delay file version 9"),
        ('{"format": "sortsketch-delays", "version": 1, "tick_ms": 0, "taps": 0, "counts": [1]}',
         "\"tick_ms\" must be a positive number"),
        ('{"format": "sortsketch-delays", "version": 1, "tick_ms": 100, "taps": -1, '
         '"counts": [1]}', "\"taps\" must be a whole number"),
        ('{"format": "sortsketch-delays", "version": 1, "tick_ms": 100, "taps": 0, '
         '"counts": [1, -1]}', "\"counts\" must be 1 to 41 finite numbers >= 0, not all 0"),
        ('{"format": "sortsketch-delays", "version": 1, "tick_ms": 100, "taps": 0, '
         '"counts": [0, 0]}', "\"counts\" must be 1 to 41 finite numbers >= 0, not all 0"),
        ('{"format": "sortsketch-delays", "version": 1, "tick_ms": 50, "taps": 0, '
         '"counts": [1]}', "ticks of 50 ms, the sketch ticks every 100 ms"),
    ],
)
def test_a_bad_delay_file_is_one_line_naming_it(tmp_path, content, message) -> None:
    path = tmp_path / "bad.delays.json"
    path.write_text(content)
    with pytest.raises(SortsketchError) as info:
        load_delay_prior(path, tick_ms=100.0)
    text = str(info.value)
    assert text.startswith(str(path) + ": ")
    assert message in text
    assert "\n" not in text


def test_a_missing_or_folder_delay_file_is_one_line(tmp_path) -> None:
    with pytest.raises(SortsketchError, match="no such delay file"):
        load_delay_prior(tmp_path / "nope.json")
    with pytest.raises(SortsketchError, match="is a directory"):
        load_delay_prior(tmp_path)


def test_the_saved_file_is_the_documented_json(tmp_path) -> None:
    path = tmp_path / "d.json"
    save_delay_prior(path, DelayPrior(100.0, np.array([1.0, 2.0]), 1))
    doc = json.loads(path.read_text())
    assert doc == {"format": "sortsketch-delays", "version": 1, "tick_ms": 100.0, "taps": 1,
                   "counts": [1.0, 2.0]}


def test_window_evidence_is_unchanged_and_credit_evidence_keeps_its_delays() -> None:
    program = compile_source(RAMP)
    n = 30
    inputs = {"x": np.arange(n, dtype=np.float64), "nextTapped": taps(n, 20)}
    recorded = ["a"] * 20 + ["b"] * 10
    window = evidence_of(program, inputs, n, label="w", states=recorded, window_ms=500)
    assert window.example.soft is None and window.delays is None
    assert list(window.example.target) == ["a"] * 15 + ["b"] * 15
    credit = evidence_of(program, inputs, n, label="c", states=recorded,
                         feedback_model="credit")
    assert credit.example.soft is not None and credit.delays is not None
    assert credit.delays.sum() == pytest.approx(1.0)
    with pytest.raises(UsageError, match="window or credit"):
        evidence_of(program, inputs, n, label="x", states=recorded,
                    feedback_model="guess")  # type: ignore[arg-type]


RECORDING = os.path.join(os.path.dirname(__file__), "..", "recordings",
                         "storytelling-sim-seed1.jsonl")


def test_repair_with_credit_saves_the_refined_delays_beside_the_posterior_and_reads_them(
    tmp_path, capsys
) -> None:
    from sortsketch.cli import main

    first = tmp_path / "p1.npz"
    argv = ["repair", "storytelling", RECORDING, "--feedback-model", "credit"]
    assert main([*argv, "--save-posterior", str(first)]) == 0
    out = capsys.readouterr().out
    saved = load_delay_prior(delay_path(first), tick_ms=100.0)
    assert saved.taps > 0  # the recording's Next taps, explained by the repaired holes
    assert f"saved to {delay_path(first)}" in out
    assert f"median {saved.median_ms():g} ms over {saved.taps} taps" in out
    # The next repair starts from the delays beside its --prior, and counts on.
    second = tmp_path / "p2.npz"
    assert main([*argv, "--prior", str(first), "--save-posterior", str(second)]) == 0
    assert capsys.readouterr().out.startswith("repaired storytelling")
    again = load_delay_prior(delay_path(second), tick_ms=100.0)
    assert again.taps > saved.taps
    assert np.all(again.counts >= saved.counts)


def test_repair_with_credit_differs_from_the_window_on_the_same_recording(capsys) -> None:
    from sortsketch.cli import main

    assert main(["repair", "storytelling", RECORDING, "--json"]) == 0
    window = json.loads(capsys.readouterr().out)
    assert main(["repair", "storytelling", RECORDING, "--json", "--feedback-model",
                 "credit"]) == 0
    credit = json.loads(capsys.readouterr().out)
    assert window["verdict"] == credit["verdict"] == "repaired"
    assert window["overlap"] != credit["overlap"]  # scored against other desired traces


def test_repair_with_a_bad_delay_file_is_one_line_and_exit_2(tmp_path, capsys) -> None:
    from sortsketch.cli import main

    bad = tmp_path / "bad.json"
    bad.write_text('{"format": "sortsketch-delays", "version": 1, "tick_ms": 100}')
    argv = ["repair", "storytelling", RECORDING, "--feedback-model", "credit"]
    assert main([*argv, "--delays", str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.endswith(f"{bad}: \"taps\" must be a whole number >= 0")
    assert "\n" not in err and "Traceback" not in err
    assert main(["repair", "storytelling", RECORDING, "--delays", str(bad)]) == 2
    assert "--delays needs --feedback-model credit" in capsys.readouterr().err


def test_the_experiment_config_refuses_unknown_people_and_tasks() -> None:
    from sortsketch.experiments import credit as experiment

    assert experiment.Config().people == ("plain", "noisy")
    with pytest.raises(UsageError, match="unknown people 'calm'"):
        experiment.Config(people=("calm",))
    with pytest.raises(UsageError, match="unknown task 'chess'"):
        experiment.Config(tasks=("chess",))
    small = experiment.quick(experiment.Config())
    assert (small.runs, small.iterations, small.test_traces) == (2, 2, 4)
    assert small.people == ("plain",)
    with pytest.raises(UsageError, match="the decision must be map or expected, not 'mean'"):
        experiment.Config(decision="mean")


def test_the_experiment_can_repair_its_people_by_expected_overlap() -> None:
    from sortsketch.experiments import credit as experiment
    from sortsketch.repair.decision import SHORTLIST

    mode = experiment.one_run("neck", "credit", 2, 6)
    expected = experiment.one_run("neck", "credit", 2, 6, decision="expected")
    assert mode["taps"][0] == expected["taps"][0]  # the same person's first session
    assert len(expected["index"]) == 2 and all(0 <= i < 714 for i in expected["index"])
    assert SHORTLIST < 714  # neck's grid is larger than the shortlist: the rule is exercised


def test_the_experiment_table_compares_credit_with_the_best_window() -> None:
    from sortsketch.experiments import credit as experiment

    names = experiment.models()
    assert names[-3:] == ["credit", "credit re-read", "credit fixed"]
    assert "window 2000" in names

    def cell(*runs: tuple[float, float]) -> dict[str, Any]:
        arr = np.array(runs)
        return {"overlap_mean": arr.mean(axis=0).tolist(), "overlap_sd": [0.0, 0.0],
                "taps_mean": [1, 0], "overlap_runs": arr.tolist()}

    per = {m: cell((0.5, 0.5), (0.5, 0.5)) for m in names}
    per["window 1500"] = cell((0.8, 0.9), (0.8, 0.9))
    # Person by person, credit is 0.1 above and 0.0 below the best window at the end.
    per["credit"] = cell((0.85, 1.0), (0.85, 0.9))
    results = {"models": names, "people": {"plain": {"neck": per}}}
    assert experiment.best_window(per, names) == "window 1500"
    text = experiment.table(results)
    assert ("| plain | neck | 0.500 → 0.500 | W = 1500 ms: 0.800 → 0.900 | 0.850 → 0.950 | "
            "0.500 → 0.500 | 0.500 → 0.500 | +0.050 ± 0.050 | -0.400 ± 0.000 | "
            "-0.400 ± 0.000 |") in text
    assert set(experiment.figures(results)) == {"credit"}


# x steps (sessions 1-6: when the person wanted "b", the inputs say) or ramps (session 7:
# they do not); every session ends in a Next tap 8 ticks after the wish.
STEP_OR_RAMP = """
program steps;
tick 100;
states "a", "b";
input x: number;
input nextTapped: event;
feedback nextTapped: next;
hole th ~ uniform(0, 30, step=1) = 30;
transition {
  if (curState == "a") { if (x > th || nextTapped) { return "b"; } }
}
"""


def test_re_reading_carries_the_delay_the_steps_pin_down_to_the_ramp_they_do_not() -> None:
    from sortsketch.experiments.credit import read_with, reread_repair

    program = compile_source(STEP_OR_RAMP)
    n = 45
    recorded = ["a"] * 38 + ["b"] * 7
    step = np.where(np.arange(n) >= 30, 100.0, 0.0)
    ramp = np.arange(n, dtype=np.float64)
    sessions = [
        evidence_of(program, {"x": x, "nextTapped": taps(n, 38)}, n, label=f"s{k}",
                    states=recorded, feedback_model="credit")
        for k, x in enumerate([step] * 6 + [ramp])
    ]
    engine = VectorizedEngine(program)
    # Read with the broad prior (median 2.2 s), the ramp asks for "b" about 22 ticks before
    # the tap: th = 14 or 15 (tick 15 is b with probability exactly 1/2).
    broad = repair(program, read_with(program, sessions, DelayPrior.broad(100.0)),
                   engine=engine)
    assert broad.holes["th"] in (14, 15)
    # Those holes explain the six steps' taps with 8 ticks (the step at 30 is the earliest
    # they can switch) and the ramp's with 22 or 23: the delays learned have median 0.8 s,
    # and the ramp re-read with them asks for "b" from tick 30: th = 29.
    outcome, delays = reread_repair(program, sessions, program.initial_holes(), engine)
    assert delays.taps == 7 and delays.median_ms() == 800.0
    assert outcome.holes["th"] == 29
