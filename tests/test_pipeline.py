"""The one repair pipeline (sortsketch.repair.pipeline): no evidence, no change; ties keep
the current holes; every caller (CLI, session loop, experiments, review) goes through it."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from sortsketch.cli import main
from sortsketch.engine.interpreter import run_trace
from sortsketch.engine.vectorized import VectorizedEngine
from sortsketch.experiments import simulation as experiments
from sortsketch.language import compile_source, load
from sortsketch.language.ast import Value
from sortsketch.repair import Example
from sortsketch.repair.pipeline import (
    Algorithm,
    Method,
    evidence_of,
    holes_from_posterior,
    load_evidence,
    load_prior,
    repair,
)
from sortsketch.repair.posterior import Posterior, save_posterior
from sortsketch.review.api import ReviewSession
from sortsketch.session import interact
from sortsketch.traces import RecordingWriter

# ``level`` does not matter on a trace where x is only ever 0 or 5: its three
# values tie. Grid order: level (1, 2, 3) outermost, above (false, true) fastest.
TIE = """program tie;
tick 100;
states "lo", "hi";
input x: number;
input back: event;
feedback back: back;
hole level ~ uniform(1, 3, step=1) = 3;
hole above ~ bernoulli(0.5) = false;
transition {
  if (above ? x > level : x < level) { return "hi"; }
  return "lo";
}
"""
PROGRAM = compile_source(TIE, "tie.sks")
X = np.array([0, 5, 5, 0, 5, 0, 0, 5], dtype=float)
WANT = ["hi" if v == 5 else "lo" for v in X]  # needs above = true; any level


def example() -> Example:
    return Example({"x": X, "back": np.zeros(len(X), dtype=bool)}, len(X), WANT)


@pytest.mark.parametrize("method", ["bayes", "search"])
def test_holes_that_already_give_the_target_are_not_moved_to_the_first_tie(method: str) -> None:
    outcome = repair(PROGRAM, [example()], method=method, current={"level": 3, "above": True},
                     engine=VectorizedEngine(PROGRAM))
    # (3, true) scores 1.0 like (1, true) and (2, true): no evidence against it
    assert (outcome.verdict, outcome.holes) == ("nothing to repair", {"level": 3, "above": True})
    outcome = repair(PROGRAM, [example()], method=method, current={"level": 3, "above": False})
    assert (outcome.verdict, outcome.holes) == ("repaired", {"level": 1.0, "above": True})


@pytest.mark.parametrize("method", ["bayes", "search"])
def test_a_tie_with_the_best_that_is_not_perfect_keeps_the_current_holes(method: str) -> None:
    # one tick no setting can get right: the best overlap is 7/8, shared by three points
    want = [*WANT[:-1], "lo"]
    ex = dataclasses.replace(example(), target=want)
    outcome = repair(PROGRAM, [ex], method=method, current={"level": 2, "above": True})
    assert outcome.verdict == "kept"
    assert outcome.holes == {"level": 2, "above": True}
    assert outcome.changed_names == []
    assert outcome.overlap_before == outcome.overlap_after == [7 / 8]
    # ties among points other than the current ones go to the first in grid order
    outcome = repair(PROGRAM, [ex], method=method, current={"level": 2, "above": False})
    assert (outcome.verdict, outcome.holes) == ("repaired", {"level": 1.0, "above": True})
    assert outcome.changed_names == ["level", "above"]


def test_nothing_to_repair_leaves_the_prior_unchanged_and_scores_nothing() -> None:
    prior = Posterior.prior_of(PROGRAM, np.full(6, 1 / 6))
    outcome = repair(PROGRAM, [example()], current={"level": 1, "above": True}, prior=prior)
    assert outcome.verdict == "nothing to repair"
    assert outcome.posterior is prior
    assert outcome.scores is None
    assert outcome.holes == outcome.old == {"level": 1, "above": True}


def test_a_kept_repair_is_what_a_saved_posterior_says_to_run(tmp_path: Path) -> None:
    want = [*WANT[:-1], "lo"]
    ex = dataclasses.replace(example(), target=want)
    outcome = repair(PROGRAM, [ex], current={"level": 3, "above": True})
    assert outcome.verdict == "kept" and outcome.posterior is not None
    assert outcome.posterior.map_holes() == {"level": 1.0, "above": True}  # first of the ties
    save_posterior(tmp_path / "p.npz", outcome.posterior)
    loaded = load_prior(PROGRAM, tmp_path / "p.npz")
    assert holes_from_posterior(PROGRAM, loaded) == {"level": 3.0, "above": True}


def test_holes_off_the_grid_are_repaired_from_the_prior() -> None:
    # a recording may hold values outside today's grid (the authors' +-MAX sentinels)
    outcome = repair(PROGRAM, [example()], current={"level": -1.7976931348623157e308,
                                                    "above": False})
    assert outcome.old["level"] == -1.7976931348623157e308
    assert outcome.overlap_before == [0.5]  # x < -MAX never holds: always "lo", half right
    assert outcome.verdict == "repaired"
    assert outcome.holes == {"level": 1.0, "above": True}


class SteppingClock:
    """A fake clock that moves on 0.25 s each time it is read."""

    def __init__(self) -> None:
        self.now = 10.0

    def __call__(self) -> float:
        self.now += 0.25
        return self.now


@pytest.mark.parametrize("algorithm", ["exhaustive", "coordinate"])
@pytest.mark.parametrize("method", ["bayes", "search"])
@pytest.mark.parametrize("current", [{"level": 3, "above": False}, {"level": 3, "above": True}])
def test_a_repair_times_itself_by_the_clock_it_is_given(
    algorithm: Algorithm, method: Method, current: dict[str, Value]
) -> None:
    # repaired (above false) and nothing to repair (above true): one read at the start, one
    # at the end, whichever algorithm and method
    outcome = repair(PROGRAM, [example()], method=method, current=current,
                     algorithm=algorithm, clock=SteppingClock())
    assert outcome.algorithm == algorithm
    assert outcome.verdict == ("nothing to repair" if current["above"] else "repaired")
    assert outcome.seconds == 0.25


def test_the_implicit_correction_is_scored_without_the_taps() -> None:
    states = ["lo", "lo", "hi", "hi", "hi", "hi", "hi", "hi"]
    back = np.zeros(8, dtype=bool)
    back[2] = True  # "go back": the switch to hi at tick 2 was wrong
    ev = evidence_of(PROGRAM, {"x": X, "back": back}, 8, label="t", states=states)
    assert ev.taps == 1
    assert ev.example.target == ["hi", "hi", "hi", "hi", "hi", "hi", "hi", "hi"]
    assert not ev.example.inputs["back"].any()


def _write(path: Path, program_name: str, holes: dict, x: np.ndarray, states: list[str],
           taps: dict[int, str] | None = None) -> Path:
    with RecordingWriter(path, {"program": program_name, "tick_ms": 100, "holes": holes}) as w:
        for t, (v, s) in enumerate(zip(x.tolist(), states, strict=True)):
            w.write(t * 100.0, "x", v)
            if taps and t in taps:
                w.write(t * 100.0, taps[t], True)
            w.write(t * 100.0, "state", s)
    return path


def test_cli_repair_without_taps_changes_nothing_and_writes_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    sketch = tmp_path / "tie.sks"
    sketch.write_text(TIE, encoding="utf-8")
    holes = {"level": 2.0, "above": False}
    states = run_trace(PROGRAM, {"x": X, "back": np.zeros(8, dtype=bool)}, 8, holes).states
    rec = _write(tmp_path / "r.jsonl", "tie", holes, X, states)
    posterior = tmp_path / "p.npz"
    for method in ("bayes", "search"):
        extra = ["--save-posterior", str(posterior)] if method == "bayes" else []
        assert main(["repair", str(sketch), str(rec), "--method", method, "--json", *extra]) == 0
        result = json.loads(capsys.readouterr().out)
        assert result["verdict"] == "nothing to repair"
        assert result["holes"] == result["old_holes"] == holes  # the recording's, not defaults
        assert result["changed"] == []
    assert not posterior.exists()


def test_load_evidence_takes_the_holes_from_the_recording_and_set_on_top(tmp_path: Path) -> None:
    holes = {"level": 2.0, "above": True}
    rec = _write(tmp_path / "r.jsonl", "tie", holes, X, WANT)
    assert load_evidence(PROGRAM, rec).holes == holes
    assert load_evidence(PROGRAM, rec, holes={"level": 1.0}).holes == {"level": 1.0,
                                                                       "above": True}


def test_a_session_interaction_without_taps_is_nothing_to_repair(tmp_path: Path) -> None:
    program = load("neck")
    done = interact(program, program.initial_holes(), 0, tmp_path / "r.jsonl", max_ms=1000)
    assert done.taps == 0
    ev = load_evidence(program, tmp_path / "r.jsonl")
    outcome = repair(program, [ev.example], current=ev.holes)
    assert outcome.verdict == "nothing to repair"


def test_the_review_page_repairs_nothing_without_evidence(tmp_path: Path) -> None:
    sketch = tmp_path / "tie.sks"
    sketch.write_text(TIE, encoding="utf-8")
    holes = {"level": 3.0, "above": True}
    _write(tmp_path / "r.jsonl", "tie", holes, X, WANT)
    session = ReviewSession([tmp_path], sketch=str(sketch))
    session.setup()
    for method in ("bayes", "search"):
        summary = session.repair(["r.jsonl"], method)
        assert summary["verdict"] == "nothing to repair"
        assert [(h["old"], h["new"], h["changed"]) for h in summary["holes"]] == [
            (3, 3, False), (True, True, False)]
    # a Go back tap at tick 1 asks for a change: now there is evidence
    _write(tmp_path / "tapped.jsonl", "tie", holes, X, WANT, taps={1: "back"})
    session.setup()
    summary = session.repair(["tapped.jsonl"], "bayes")
    assert summary["verdict"] != "nothing to repair"


def test_the_experiment_keeps_holes_that_already_reproduce_the_training_truth(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    program = load("neck")
    real_sim = experiments._sim

    def sim_the_initial_holes_get_right(task: str, seed: int, sensors: str = "paper") -> object:
        sim = real_sim(task, seed, sensors)
        truth = run_trace(program, sim.inputs, sim.n_ticks, program.initial_holes()).states
        return dataclasses.replace(sim, truth=truth)

    monkeypatch.setattr(experiments, "_sim", sim_the_initial_holes_get_right)
    start = VectorizedEngine(program).grid.index_of(program.initial_holes())
    out = experiments.one_run("neck", 3, 5)
    assert out["search"]["index"] == out["bayes"]["index"] == [start] * 3


def test_a_recording_as_its_own_target_spans_its_quiet_last_ticks(tmp_path: Path) -> None:
    from sortsketch.traces import load_target, load_trace

    path = tmp_path / "quiet.jsonl"
    with RecordingWriter(path, {"program": "tie", "tick_ms": 100, "holes": {}}) as w:
        w.write(0.0, "x", 5.0)
        w.write(0.0, "state", "hi")
        w.write_end(1000.0, 10)  # ten ticks ran; nothing was recorded after the first
    trace = load_trace(path, PROGRAM.inputs, PROGRAM.tick_ms)
    assert trace.n_ticks == 10
    assert load_target(path, PROGRAM.tick_ms) == ["hi"] * 10
    ev = load_evidence(PROGRAM, path, target_path=path)
    assert ev.example.n_ticks == 10
