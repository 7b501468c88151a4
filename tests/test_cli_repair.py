"""``sortsketch repair`` and ``sortsketch apply`` end to end (in process, real files)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from sortsketch.cli import main
from sortsketch.engine.interpreter import run_trace
from sortsketch.language import compile_source
from sortsketch.repair.corrections import overlap
from sortsketch.repair.posterior import load_posterior

SKETCH = """program tiny;
tick 100;
states "lo", "hi";
input x: number;
input back: event;
feedback back: back;
hole above ~ bernoulli(0.3);
hole level ~ categorical(1: 1, 2: 2, 3: 1);
transition {
  if (above ? x > level : x < level) { return "hi"; }
  return "lo";
}
"""

X = [0.0, 1.5, 2.5, 3.5, 2.5, 0.5, 1.5, 3.5]
TARGET = ["lo", "hi", "hi", "hi", "hi", "lo", "hi", "hi"]


@pytest.fixture
def files(tmp_path: Path) -> dict[str, Path]:
    sketch = tmp_path / "tiny.sks"
    sketch.write_text(SKETCH, encoding="utf-8")
    data = tmp_path / "in.csv"
    data.write_text("x,back\n" + "".join(f"{v},0\n" for v in X), encoding="utf-8")
    target = tmp_path / "target.json"
    target.write_text(json.dumps(TARGET), encoding="utf-8")
    return {"sketch": sketch, "input": data, "target": target, "dir": tmp_path}


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


class SteppingClock:
    """A ``time`` stand-in whose ``perf_counter`` moves 1.5 s on every reading."""

    def __init__(self) -> None:
        self.now = 100.0

    def perf_counter(self) -> float:
        self.now += 1.5
        return self.now


def test_repair_json_has_the_documented_fields(
    files: dict[str, Path], capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    import sortsketch.repair.pipeline

    monkeypatch.setattr(sortsketch.repair.pipeline, "time", SteppingClock())
    code, out, err = run(capsys, "repair", str(files["sketch"]), str(files["input"]),
                         "--target", str(files["target"]), "--method", "search", "--json")
    assert (code, err) == (0, "")
    result = json.loads(out)
    assert {"method", "holes", "overlap", "grid_size", "seconds"} <= set(result)
    assert result["method"] == "search"
    assert result["holes"] == {"above": True, "level": 1}
    assert result["overlap"] == [1.0]
    assert result["grid_size"] == 6
    assert result["seconds"] == 1.5  # the scoring's time as the (stepping) clock read it


def test_repair_bayes_saves_a_posterior_that_continues_as_a_prior(
    files: dict[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    post = files["dir"] / "post.npz"
    args = ["repair", str(files["sketch"]), str(files["input"]), "--target", str(files["target"])]
    code, out, _ = run(capsys, *args, "--decision", "map", "--save-posterior", str(post), "--json")
    assert code == 0
    first = load_posterior(post)
    assert json.loads(out)["holes"] == {"above": True, "level": 2}  # the prior favours level 2
    # no --decision: a posterior made with the MAP goes on with it
    code, out, _ = run(capsys, *args, "--prior", str(post), "--save-posterior", str(post), "--json")
    assert code == 0
    second = load_posterior(post)
    assert len(second.history) == 2
    program = compile_source(SKETCH, "tiny.sks")
    inputs = {"x": np.array(X), "back": np.zeros(len(X), dtype=bool)}
    ov = np.array([
        overlap(run_trace(program, inputs, len(X), first.grid.point(i)).states, TARGET)
        for i in range(6)
    ])
    expected = first.probs * ov / (first.probs * ov).sum()
    np.testing.assert_allclose(second.probs, expected, rtol=1e-12)
    assert second.probs[3] > first.probs[3]  # the perfect fit gains, but not yet enough
    assert int(np.argmax(expected)) == 4
    assert json.loads(out)["holes"] == {"above": True, "level": 2}


def test_repair_without_target_uses_the_implicit_correction(
    files: dict[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    code, out, err = run(capsys, "repair", str(files["sketch"]), str(files["input"]), "--json",
                         "--window-ms", "500")
    assert (code, err) == (0, "")
    assert json.loads(out)["method"] == "bayes"


def _bad(files: dict[str, Path], tmp: Path) -> dict[str, list[str]]:
    short = tmp / "short.json"
    short.write_text(json.dumps(TARGET[:-1]), encoding="utf-8")
    unknown = tmp / "unknown.json"
    unknown.write_text(json.dumps(["lo"] * 7 + ["mid"]), encoding="utf-8")
    nocol = tmp / "nocol.csv"
    nocol.write_text("back\n" + "0\n" * len(X), encoding="utf-8")
    corrupt = tmp / "corrupt.npz"
    corrupt.write_bytes(b"PK\x03\x04 garbage")
    sk, inp, tg = str(files["sketch"]), str(files["input"]), str(files["target"])
    other = tmp / "other.sks"
    other.write_text(SKETCH.replace("program tiny", "program other"), encoding="utf-8")
    foreign = tmp / "foreign.npz"
    assert main(["repair", str(other), inp, "--target", tg, "--save-posterior", str(foreign)]) == 0
    truncated = tmp / "truncated.npz"
    truncated.write_bytes(foreign.read_bytes()[:200])
    return {
        "the target has 7 ticks, the trace has 8": ["repair", sk, inp, "--target", str(short)],
        'state "mid" is not a state of tiny': ["repair", sk, inp, "--target", str(unknown)],
        "missing column 'x'": ["repair", sk, str(nocol), "--target", tg],
        "corrupt or truncated": ["repair", sk, inp, "--target", tg, "--prior", str(corrupt)],
        "truncated": ["repair", sk, inp, "--target", tg, "--prior", str(truncated)],
        "another version of the sketch": ["repair", sk, inp, "--target", tg, "--prior",
                                          str(foreign)],
    }


def test_bad_inputs_exit_2_with_one_line_and_overwrite_nothing(
    files: dict[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    tmp = files["dir"]
    cases = _bad(files, tmp)
    capsys.readouterr()
    saved = tmp / "saved.npz"
    saved.write_bytes(b"the old posterior")
    for message, argv in cases.items():
        code, out, err = run(capsys, *argv, "--save-posterior", str(saved))
        assert code == 2, (message, err)
        assert out == ""
        assert err.count("\n") == 1 and message in err, (message, err)
        assert "Traceback" not in err
        assert saved.read_bytes() == b"the old posterior"


def test_apply_writes_a_sketch_with_the_repaired_initial_values(
    files: dict[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    result = files["dir"] / "r.json"
    code, out, _ = run(capsys, "repair", str(files["sketch"]), str(files["input"]),
                       "--target", str(files["target"]), "--method", "search", "--json")
    result.write_text(out, encoding="utf-8")
    fixed = files["dir"] / "fixed.sks"
    code, out, err = run(capsys, "apply", str(files["sketch"]), "--holes", str(result),
                         "--out", str(fixed))
    assert (code, out, err) == (0, "", "")
    program = compile_source(fixed.read_text(encoding="utf-8"), str(fixed))
    assert program.initial_holes() == {"above": True, "level": 1.0}
    code, out, err = run(capsys, "check", str(fixed))
    assert code == 0 and "ok" in out
    post = files["dir"] / "p.npz"
    assert main(["repair", str(files["sketch"]), str(files["input"]), "--target",
                 str(files["target"]), "--decision", "map", "--save-posterior", str(post)]) == 0
    capsys.readouterr()
    code, out, err = run(capsys, "apply", str(files["sketch"]), "--holes", str(post))
    assert code == 0
    assert compile_source(out, "stdout.sks").initial_holes() == {"above": True, "level": 2.0}
