"""Which holes to run (sortsketch.repair.decision): the posterior's mode or the best expected overlap."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from sortsketch.cli import main
from sortsketch.errors import UsageError
from sortsketch.language import compile_source
from sortsketch.repair import Example, joint_prior
from sortsketch.repair.decision import (
    SHARPNESS_DEFAULT,
    SHORTLIST,
    choice_scores,
    expected_overlaps,
    predictive,
    sharpened,
)
from sortsketch.repair.exhaustive import engine_for
from sortsketch.repair.pipeline import (
    decision_for,
    holes_from_posterior,
    repair,
    resolved_decision,
)
from sortsketch.repair.posterior import Posterior, load_posterior

THREE = """program three;
tick 100;
states "lo", "hi";
input x: number;
hole level ~ categorical(1: 2, 2: 1, 3: 1) = 3;
transition {
  if (x > level) { return "hi"; }
  return "lo";
}
"""
PROGRAM = compile_source(THREE, "three.sks")
X = [0.0, 1.5, 2.5, 3.5]
LEVEL_2 = ["lo", "lo", "hi", "hi"]  # what level 2 does; level 1: lo hi hi hi; level 3: lo lo lo hi


def wanted() -> Example:
    return Example({"x": np.array(X)}, 4, LEVEL_2)


def test_the_mode_and_the_best_expected_overlap_differ_as_worked_by_hand() -> None:
    # prior .5 : .25 : .25, overlaps with the wish .75, 1, .75: posterior .4615, .3077, .2308
    mode = repair(PROGRAM, [wanted()], decision="map")
    expected = repair(PROGRAM, [wanted()], decision="expected", sharpness=1)
    assert isinstance(mode.posterior, Posterior) and isinstance(expected.posterior, Posterior)
    np.testing.assert_allclose(mode.posterior.probs, np.array([0.375, 0.25, 0.1875]) / 0.8125)
    assert mode.holes == {"level": 1.0} and mode.overlap_after == [0.75]
    # expected overlaps: level 1 .8077, level 2 .8269, level 3 .6923 (pairwise .75, .5, .75)
    assert expected.holes == {"level": 2.0} and expected.overlap_after == [1.0]
    # the posterior is the same either way; the decision is recorded beside it
    np.testing.assert_array_equal(expected.posterior.probs, mode.posterior.probs)
    assert expected.posterior.settings == {"expected_sharpness": 1.0}
    assert mode.posterior.settings == {}
    assert expected.posterior.history[-1]["holes"] == {"level": 2.0}


def test_expected_overlap_is_the_posterior_average_of_pairwise_overlaps() -> None:
    from sortsketch.simulation.humans import simulate, sketch_for

    program = sketch_for("neck")
    engine = engine_for(program)
    sim = simulate("neck", np.random.default_rng(3))
    run = engine.run(sim.inputs, sim.n_ticks)
    probs = np.random.default_rng(4).dirichlet(np.full(engine.grid.size, 0.3))
    got = expected_overlaps([run], probs)
    traces = [np.array(run.states_of(i)) for i in range(engine.grid.size)]
    for i in np.random.default_rng(5).choice(engine.grid.size, 25, replace=False):
        by_definition = sum(p * float(np.mean(traces[i] == t)) for p, t in zip(probs, traces, strict=True))
        assert got[i] == pytest.approx(by_definition, rel=1e-9)
    q = predictive(run, probs)
    np.testing.assert_allclose(q.sum(axis=1), 1.0)
    # the choice is made among the most probable points only (neck: 714 > 256)
    prior = joint_prior(program)
    scores = choice_scores([run], probs, prior, 10.0)
    sharp = sharpened(probs, prior, 10.0)
    listed = np.isfinite(scores)
    assert listed.sum() == SHORTLIST
    assert sharp[listed].min() >= sharp[~listed].max()
    np.testing.assert_array_equal(scores[listed], expected_overlaps([run], sharp)[listed])


def test_sharpening_raises_each_traces_likelihood_to_the_power_beta() -> None:
    prior = np.array([0.5, 0.25, 0.25, 0.0])
    one, two = np.array([0.9, 0.5, 0.2, 1.0]), np.array([0.4, 1.0, 0.6, 1.0])
    post = prior * one * two / (prior * one * two).sum()
    want = prior * (one * two) ** 3
    np.testing.assert_allclose(sharpened(post, prior, 3.0), want / want.sum())
    np.testing.assert_allclose(sharpened(post, prior, 0.0), prior)
    assert sharpened(post, prior, 1.0) is post
    assert sharpened(post, prior, 3.0)[3] == 0.0  # what the prior excludes stays excluded


def test_a_tie_in_expected_overlap_keeps_the_current_holes() -> None:
    # β = 0: the prior alone; levels 1 and 2 tie at .8125, level 3 .6875
    level_1 = Example({"x": np.array(X)}, 4, ["lo", "hi", "hi", "hi"])
    kept = repair(PROGRAM, [level_1], current={"level": 2}, decision="expected", sharpness=0)
    assert kept.verdict == "kept" and kept.holes == {"level": 2.0}
    moved = repair(PROGRAM, [level_1], decision="expected", sharpness=0)
    assert moved.verdict == "repaired" and moved.holes == {"level": 1.0}  # first in grid order
    nothing = repair(PROGRAM, [wanted()], current={"level": 2}, decision="expected")
    assert nothing.verdict == "nothing to repair"


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"decision": "mean"}, "the decision must be map or expected, not 'mean'"),
        ({"decision": "expected", "sharpness": -1}, "sharpness must be a number from 0 to 1000"),
        ({"decision": "expected", "method": "search"}, "needs --method bayes"),
        ({"decision": "expected", "algorithm": "coordinate"}, "small enough to enumerate"),
    ],
)
def test_bad_decisions_are_one_line_usage_errors(kwargs: dict, message: str) -> None:
    with pytest.raises(UsageError, match=message):
        repair(PROGRAM, [wanted()], **kwargs)


def test_decision_for_takes_the_flag_then_the_file_then_the_mode() -> None:
    prior = Posterior.prior_of(PROGRAM, joint_prior(PROGRAM))
    assert decision_for(None)[0] is None  # the grid's default (resolved_decision)
    assert decision_for(prior)[0] == "map"  # a file made with the MAP goes on with it
    assert decision_for(None, sharpness=2) == ("expected", 2.0)
    assert decision_for(None, "expected") == ("expected", 10.0)
    assert decision_for(prior, "expected", 4) == ("expected", 4.0)
    prior.settings = {"expected_sharpness": 10.0}
    assert decision_for(prior) == ("expected", 10.0)
    assert decision_for(prior, sharpness=2) == ("expected", 2.0)
    assert decision_for(prior, "map")[0] == "map"
    with pytest.raises(UsageError, match="a sharpness is for the expected-overlap decision"):
        decision_for(None, "map", sharpness=2)


def repair_args(folder: Path) -> list[str]:
    """``repair`` of THREE on X towards level 2's trace, its files written in ``folder``."""
    sketch = folder / "three.sks"
    sketch.write_text(THREE, encoding="utf-8")
    data = folder / "in.csv"
    data.write_text("x\n" + "".join(f"{v}\n" for v in X), encoding="utf-8")
    target = folder / "target.json"
    target.write_text(json.dumps(LEVEL_2), encoding="utf-8")
    return ["repair", str(sketch), str(data), "--target", str(target)]


def test_a_saved_expected_choice_is_what_the_next_repair_and_session_run(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    post = tmp_path / "p.npz"
    base = repair_args(tmp_path)
    assert main([*base, "--decision", "expected", "--sharpness", "1",
                 "--save-posterior", str(post)]) == 0
    saved = load_posterior(post)  # read back as the next session reads it
    assert saved.settings == {"expected_sharpness": 1.0}
    assert saved.map_holes() == {"level": 1.0}
    assert holes_from_posterior(PROGRAM, saved) == {"level": 2.0}
    # no flags: the file's decision goes on (posterior .4186 .3721 .2093: the mode stays level 1)
    capsys.readouterr()
    assert main([*base, "--prior", str(post), "--save-posterior", str(post), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["holes"] == {"level": 2}
    again = load_posterior(post)
    assert again.settings == {"expected_sharpness": 1.0} and len(again.history) == 2
    assert again.map_holes() == {"level": 1.0}
    assert holes_from_posterior(PROGRAM, again) == {"level": 2.0}


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--decision", "map", "--sharpness", "2"],
         "a sharpness is for the expected-overlap decision"),
        (["--decision", "expected", "--method", "search"], "needs --method bayes"),
        (["--decision", "expected", "--sharpness", "5000"], "5000 is outside [0, 1000]"),
        (["--decision", "median"], "invalid choice: 'median'"),
    ],
)
def test_bad_decision_flags_are_one_line_and_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], flags: list[str], message: str
) -> None:
    assert main([*repair_args(tmp_path), *flags]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert message in err[-1] and "Traceback" not in "\n".join(err)


@pytest.mark.parametrize(
    ("flags", "settings"),
    [([], {"expected_sharpness": 10.0}),  # the default on an enumerated grid
     (["--decision", "expected", "--sharpness", "3"], {"expected_sharpness": 3.0}),
     (["--decision", "map"], {})],
)
def test_a_session_resumes_with_the_holes_it_chose_and_its_decision(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], flags: list[str],
    settings: dict[str, float],
) -> None:
    post = tmp_path / "p.npz"
    common = ["session", "neck", "--fast", "--iterations", "1", "--posterior", str(post),
              "--record", str(tmp_path / "rec")]
    assert main([*common, *flags]) == 0
    first = load_posterior(post)
    assert first.settings == settings
    chosen = first.history[-1]["holes"]
    from sortsketch.simulation.humans import sketch_for

    neck = sketch_for("neck")
    assert holes_from_posterior(neck, first) == neck.bind(chosen)
    # resumed without flags: the second interaction runs the chosen holes, and goes on choosing so
    assert main([*common, "--seed", "1"]) == 0
    second = load_posterior(post)
    assert second.settings == settings
    recordings = sorted((tmp_path / "rec").glob("*.jsonl"))
    header = json.loads(recordings[-1].read_text(encoding="utf-8").splitlines()[0])
    assert {k: header["holes"][k] for k in chosen} == chosen
    capsys.readouterr()


def test_the_default_is_the_expected_overlap_on_an_enumerated_grid_and_the_mode_elsewhere() -> None:
    default = repair(PROGRAM, [wanted()])
    assert default.holes == {"level": 2.0} != repair(PROGRAM, [wanted()], decision="map").holes
    assert isinstance(default.posterior, Posterior)
    assert default.posterior.settings == {"expected_sharpness": SHARPNESS_DEFAULT}
    assert resolved_decision(PROGRAM, "bayes", None) == "expected"
    assert resolved_decision(PROGRAM, "bayes", "map") == "map"
    assert resolved_decision(PROGRAM, "search", None) == "map"
    assert resolved_decision(PROGRAM, "bayes", None, algorithm="coordinate") == "map"
    # a searched grid has no expectation to take: the default is not refused there
    searched = repair(PROGRAM, [wanted()], algorithm="coordinate")
    assert searched.algorithm == "coordinate" and searched.posterior is not None
    assert "expected_sharpness" not in searched.posterior.settings


@pytest.mark.parametrize(
    ("flags", "line", "decision"),
    [([], "  decision: the best expected overlap of the most probable points (β = 10)",
      "expected"),
     (["--decision", "map"], "  decision: the posterior's mode (MAP)", "map"),
     (["--method", "search"], None, None)],
)
def test_repair_says_which_decision_chose_the_holes(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], flags: list[str], line: str | None,
    decision: str | None,
) -> None:
    assert main([*repair_args(tmp_path), *flags]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [x for x in lines if x.startswith("  decision:")] == ([line] if line else [])
    assert main([*repair_args(tmp_path), *flags, "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["decision"] == decision
