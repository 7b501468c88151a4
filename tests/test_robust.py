"""Feedback that may be wrong (sortsketch.repair.robust): a tap errs with rate ε."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from sortsketch.cli import main
from sortsketch.errors import UsageError
from sortsketch.language import compile_source
from sortsketch.repair import Example
from sortsketch.repair.pipeline import evidence_of, repair, settings_for
from sortsketch.repair.posterior import Posterior, load_posterior
from sortsketch.repair.robust import one_hot, with_feedback_error

THREE = """program three;
tick 100;
states "lo", "hi";
input x: number;
hole level ~ categorical(1: 1, 2: 2, 3: 1) = 2;
transition {
  if (x > level) { return "hi"; }
  return "lo";
}
"""
PROGRAM = compile_source(THREE, "three.sks")
X = np.array([0.0, 1.5, 2.5, 3.5])
RECORDED = ["lo", "lo", "lo", "hi"]  # what level 3 does
WRONG = ["lo", "hi", "hi", "hi"]  # a wrong tap rewrote ticks 1-2: what level 1 does


def tapped() -> Example:
    """A corrected trace from one wrong tap: overlaps of levels 1, 2, 3 with it 1, .75, .5;
    with the recorded trace .5, .75, 1."""
    return Example({"x": X}, 4, WRONG, recorded=RECORDED)


def test_a_wrong_tap_moves_the_posterior_less_with_a_feedback_error_rate() -> None:
    # prior 1:2:1; ε = 0: (.25 x 1, .5 x .75, .25 x .5) / .75
    plain = repair(PROGRAM, [tapped()], current={"level": 2})
    # ε = .3: likelihood .7 x (1, .75, .5) + .3 x (.5, .75, 1) = (.85, .75, .65)
    robust = repair(PROGRAM, [tapped()], current={"level": 2}, feedback_error=0.3)
    assert isinstance(plain.posterior, Posterior) and isinstance(robust.posterior, Posterior)
    np.testing.assert_allclose(plain.posterior.probs, np.array([0.25, 0.375, 0.125]) / 0.75)
    np.testing.assert_allclose(
        robust.posterior.probs, np.array([0.25 * 0.85, 0.5 * 0.75, 0.25 * 0.65]) / 0.75
    )
    # the level the wrong tap asks for gains less: .25 -> .283 instead of .333
    assert robust.posterior.probs[0] < plain.posterior.probs[0]
    # the overlaps shown are still the plain ones
    assert robust.overlap_before == plain.overlap_before == [0.75]
    assert robust.posterior.settings == {"feedback_error": 0.3, "expected_sharpness": 10.0}
    assert robust.posterior.history[-1]["feedback_error"] == 0.3


def test_a_given_target_has_no_taps_to_be_wrong() -> None:
    given = Example({"x": X}, 4, WRONG)
    assert with_feedback_error(PROGRAM.states, given, 0.3) is given
    a = repair(PROGRAM, [given], current={"level": 2})
    b = repair(PROGRAM, [given], current={"level": 2}, feedback_error=0.3)
    assert isinstance(a.posterior, Posterior) and isinstance(b.posterior, Posterior)
    np.testing.assert_array_equal(a.posterior.probs, b.posterior.probs)


def test_the_soft_target_mixes_the_correction_and_the_recording() -> None:
    soft = with_feedback_error(PROGRAM.states, tapped(), 0.25).soft
    assert soft is not None
    np.testing.assert_allclose(soft, [[1, 0], [0.25, 0.75], [0.25, 0.75], [0, 1]])
    np.testing.assert_allclose(soft.sum(axis=1), 1.0)


def test_evidence_from_taps_keeps_the_recorded_trace_and_a_given_target_does_not() -> None:
    inputs = {"x": X}
    derived = evidence_of(PROGRAM, inputs, 4, label="t", states=RECORDED)
    assert derived.example.recorded == RECORDED
    given = evidence_of(PROGRAM, inputs, 4, label="t", states=RECORDED, target=WRONG)
    assert given.example.recorded is None


@pytest.mark.parametrize("eps", [-0.1, 1.0, 2, float("nan")])
def test_an_error_rate_out_of_range_is_a_usage_error(eps: float) -> None:
    with pytest.raises(UsageError, match="feedback-error rate must be a number from 0"):
        repair(PROGRAM, [tapped()], current={"level": 2}, feedback_error=eps)


def test_one_hot_names_an_unknown_state() -> None:
    with pytest.raises(ValueError, match="'mid' is not one of"):
        one_hot(PROGRAM.states, ["lo", "mid"])


# The flags and the saved settings, the way a user runs them ------------------------------

TINY = """program tiny;
tick 100;
states "lo", "hi";
input x: number;
hole above ~ bernoulli(0.3);
hole level ~ categorical(1: 1, 2: 2, 3: 1);
transition {
  if (above ? x > level : x < level) { return "hi"; }
  return "lo";
}
"""
TINY_X = [0.0, 1.5, 2.5, 3.5, 2.5, 0.5, 1.5, 3.5]
TINY_TARGET = ["lo", "hi", "hi", "hi", "hi", "lo", "hi", "hi"]


def test_repair_saves_the_settings_and_the_next_repair_goes_on_with_them(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    sketch = tmp_path / "tiny.sks"
    sketch.write_text(TINY, encoding="utf-8")
    data = tmp_path / "in.csv"
    data.write_text("x\n" + "".join(f"{v}\n" for v in TINY_X), encoding="utf-8")
    target = tmp_path / "target.json"
    target.write_text(json.dumps(TINY_TARGET), encoding="utf-8")
    post = tmp_path / "p.npz"
    base = ["repair", str(sketch), str(data), "--target", str(target)]
    assert main([*base, "--forget", "0.5", "--feedback-error", "0.1",
                 "--save-posterior", str(post)]) == 0
    first = load_posterior(post)
    assert first.settings == {"forget": 0.5, "feedback_error": 0.1, "expected_sharpness": 10.0}
    # no flags: the file's settings go on
    assert main([*base, "--prior", str(post), "--save-posterior", str(post)]) == 0
    second = load_posterior(post)
    assert second.history[-1]["forget"] == 0.5 and second.settings == first.settings
    # a flag overrides the file: λ = 1 is the paper's again, and nothing is recorded for it
    assert main([*base, "--prior", str(post), "--forget", "1", "--save-posterior", str(post)]) == 0
    third = load_posterior(post)
    assert "forget" not in third.history[-1]
    assert third.settings == {"feedback_error": 0.1, "expected_sharpness": 10.0}
    capsys.readouterr()


@pytest.mark.parametrize(
    ("flag", "value", "message"),
    [("--forget", "1.5", "argument --forget: 1.5 is outside [0, 1]"),
     ("--feedback-error", "1", "argument --feedback-error: 1 is outside [0, 0.99]"),
     ("--forget", "nan", "argument --forget: nan is outside [0, 1]")],
)
def test_out_of_range_flags_are_one_line_and_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], flag: str, value: str, message: str
) -> None:
    assert main(["repair", "qa", str(tmp_path / "x.csv"), flag, value]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert message in err[-1] and "Traceback" not in "\n".join(err)


def test_settings_for_takes_the_flag_then_the_file_then_the_default() -> None:
    prior = Posterior.prior_of(PROGRAM, np.array([0.25, 0.5, 0.25]))
    assert settings_for(None) == (1.0, 0.0)
    assert settings_for(prior) == (1.0, 0.0)  # a file written before settings existed
    prior.settings = {"forget": 0.7}
    assert settings_for(prior) == (0.7, 0.0)
    assert settings_for(prior, forget=0.2, feedback_error=0.3) == (0.2, 0.3)


def test_a_session_with_the_flags_saves_a_posterior_that_records_them(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    post = tmp_path / "p.npz"
    assert main(["session", "neck", "--fast", "--iterations", "1", "--forget", "0.5",
                 "--feedback-error", "0.1", "--posterior", str(post),
                 "--record", str(tmp_path / "rec")]) == 0
    assert "repaired" in capsys.readouterr().out
    saved = load_posterior(post)  # read back the way the next session reads it
    assert saved.settings == {"forget": 0.5, "feedback_error": 0.1, "expected_sharpness": 10.0}
    assert settings_for(saved) == (0.5, 0.1)
    assert saved.history[-1]["forget"] == 0.5 and saved.history[-1]["taps"] > 0


KILLED_SESSION_SAVE = """
import os, signal, sys
import numpy as np
from sortsketch.language import compile_source
from sortsketch.repair.posterior import Posterior, save_posterior

program = compile_source(sys.argv[2], "three.sks")
newer = Posterior.prior_of(program, np.array([0.1, 0.1, 0.8]))
newer.settings = {"forget": 0.2}
os.fsync = lambda fd: os.kill(os.getpid(), signal.SIGKILL)  # killed mid-write
save_posterior(sys.argv[1], newer)
"""


def test_a_posterior_save_killed_mid_write_leaves_the_old_file_and_its_settings(
    tmp_path: Path,
) -> None:
    import signal
    import subprocess
    import sys

    from sortsketch.repair.posterior import save_posterior

    path = tmp_path / "p.npz"
    old = Posterior.prior_of(PROGRAM, np.array([0.25, 0.5, 0.25]))
    old.settings = {"forget": 0.5, "feedback_error": 0.1}
    save_posterior(path, old)
    proc = subprocess.run([sys.executable, "-c", KILLED_SESSION_SAVE, str(path), THREE],
                          timeout=300)
    assert proc.returncode == -signal.SIGKILL
    back = load_posterior(path)
    np.testing.assert_array_equal(back.probs, old.probs)
    assert back.settings == old.settings
