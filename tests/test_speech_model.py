"""Tests of the speaker model in the re-run (sortsketch.repair.speech).

The rewritten sketch is checked three ways: against the recording (the
recorded holes reproduce the recorded ``sayFinished`` and states exactly),
against an independent definition of the speaker (the original sketch stepped
by the scalar interpreter in a closed loop with a queue written in Python),
and the vectorized engine (numpy and numba) against the scalar interpreter.
"""

from __future__ import annotations

import json
from collections import deque
from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from sim_holes import GOOD_HOLES

from sortsketch.engine.interpreter import Interpreter, run_trace
from sortsketch.engine.vectorized import VectorizedEngine
from sortsketch.errors import SketchError, UsageError
from sortsketch.language import Program, compile_source, load
from sortsketch.language.ast import Value
from sortsketch.repair.evidence import evidence_of
from sortsketch.repair.pipeline import repair
from sortsketch.repair.speech import FINISHED, QUEUE, Speaker, durations_of, speaker_for
from sortsketch.simulation import ClosedLoopRun, run_closed_loop, user_for_task

SPEAKING_TASKS = ("storytelling", "qa")


def session(task: str, seed: int, holes: Mapping[str, Value] | None = None) -> ClosedLoopRun:
    program = load(task)
    return run_closed_loop(program, user_for_task(task, np.random.default_rng(seed)), holes)


def speaking_inputs(program: Program, run: ClosedLoopRun,
                    holes: Mapping[str, Value] | None = None) -> tuple[Speaker, dict]:
    speaker = speaker_for(program)
    durations = durations_of(program, speaker, run.inputs, run.n_ticks, holes)
    return speaker, speaker.inputs(run.inputs, durations)


def heard(speaker: Speaker, inputs: dict, n_ticks: int,
          holes: Mapping[str, Value] | None = None) -> tuple[list[str], np.ndarray]:
    """The speaking sketch's states and the sayFinished it heard, per tick."""
    r = run_trace(speaker.program, inputs, n_ticks, holes, keep_lets=True)
    return r.states, np.array([lets[FINISHED] for lets in r.lets], dtype=bool)


def with_own_speaker(program: Program, inputs: dict, n_ticks: int,
                     holes: Mapping[str, Value], speaker: Speaker) -> tuple[list[str], np.ndarray]:
    """The definition: the original sketch stepped tick by tick, its sayFinished from a
    Python queue of its own say outputs (durations read per tick as the model reads them:
    init's on tick 0; past :data:`QUEUE` utterances the last one's end moves on)."""
    interp = Interpreter(program, holes)
    by_text = {text: inputs[name] for name, text in speaker.texts.items()}
    queue: deque[int] = deque()
    free = -1

    def said(tick: int, outputs: tuple) -> None:
        nonlocal free
        for name, value in outputs:
            if name == "say":
                start = max(tick, free)
                free = start + max(1, int(by_text[value][max(tick, 0)]))
                if len(queue) == QUEUE:
                    queue[-1] = free
                else:
                    queue.append(free)

    said(-1, interp.reset())
    states, fired = [], []
    for t in range(n_ticks):
        done = bool(queue) and queue[0] <= t
        if done:
            queue.popleft()
        row = {n: (float(inputs[n][t]) if k == "number" else bool(inputs[n][t]))
               for n, k in program.inputs.items()}
        row[FINISHED] = done
        result = interp.step(row)
        said(t, result.outputs)
        states.append(result.state)
        fired.append(done)
    return states, np.array(fired, dtype=bool)


@pytest.mark.parametrize("task", SPEAKING_TASKS)
@pytest.mark.parametrize("good", [False, True], ids=["initial holes", "repaired holes"])
def test_the_recorded_holes_hear_the_recorded_speech_exactly(task: str, good: bool) -> None:
    program = load(task)
    holes = GOOD_HOLES[task] if good else None
    for seed in range(12):
        run = session(task, seed, holes)
        speaker, inputs = speaking_inputs(program, run, holes)
        states, fired = heard(speaker, inputs, run.n_ticks, holes)
        assert states == run.states, (task, seed)
        assert fired.tolist() == run.inputs[FINISHED].tolist(), (task, seed)


@pytest.mark.parametrize("task", SPEAKING_TASKS)
def test_other_holes_hear_their_own_speech_as_a_queue_defines_it(task: str) -> None:
    program = load(task)
    run = session(task, 4)
    speaker, inputs = speaking_inputs(program, run)
    engine = VectorizedEngine(program)
    rng = np.random.default_rng(1)
    differs = 0
    for k in rng.choice(engine.grid.size, 25, replace=False).tolist():
        holes = engine.grid.point(k)
        states, fired = heard(speaker, inputs, run.n_ticks, holes)
        want_states, want_fired = with_own_speaker(program, inputs, run.n_ticks, holes, speaker)
        assert states == want_states, holes
        assert fired.tolist() == want_fired.tolist(), holes
        differs += fired.tolist() != run.inputs[FINISHED].tolist()
    assert differs > 0  # the point of the model: candidates hear their own speech


@pytest.mark.parametrize("fsm", ["numpy", "numba"])
@pytest.mark.parametrize("task", SPEAKING_TASKS)
def test_the_vectorized_engine_runs_the_speaking_sketch_as_the_interpreter_does(
    task: str, fsm: str
) -> None:
    if fsm == "numba":
        pytest.importorskip("numba")
    program = load(task)
    run = session(task, 2)
    speaker, inputs = speaking_inputs(program, run)
    engine = VectorizedEngine(speaker.program, fsm=fsm)  # type: ignore[arg-type]
    grid_run = engine.run(inputs, run.n_ticks)
    for k in np.random.default_rng(3).choice(engine.grid.size, 20, replace=False).tolist():
        want = run_trace(speaker.program, inputs, run.n_ticks, engine.grid.point(k)).states
        assert grid_run.states_of(k) == want


SKETCH = """
program talk;
tick 100;
const hello = "hi";
const lines = ["one", "two two", "three three three"];
states "a", "b";
input x: number;
input sayFinished: event;
output say: string;
hole greeting ~ categorical("yo": 0.5, "good day": 0.5) = "yo";
hole level ~ uniform(0, 2, step=1) = 1;
var n = 0;
init { say(hello); say(greeting); }
transition {
  if (sayFinished) { n = n + 1; }
  if (curState == "a" && x > level) { say(n > 1 ? lines[n % 3] : "short"); return "b"; }
  if (curState == "b" && x <= level) { say(lines[0]); return "a"; }
}
"""


def test_every_kind_of_text_is_timed_and_a_one_tick_init_utterance_ends_on_tick_0() -> None:
    program = compile_source(SKETCH, "talk.sks")
    speaker = speaker_for(program)
    assert sorted(speaker.texts.values()) == sorted(
        ["hi", "yo", "good day", "one", "two two", "three three three", "short"])
    n = 60
    rng = np.random.default_rng(0)
    x = rng.integers(0, 3, n).astype(float)
    for first in (1, 3):
        durations = {text: np.full(n, float(1 + len(text) % 4)) for text in speaker.texts.values()}
        durations["hi"][:] = first
        inputs = speaker.inputs({"x": x, FINISHED: np.zeros(n, bool)}, durations)
        for level in (0.0, 1.0, 2.0):
            for greeting in ("yo", "good day"):
                holes = {"greeting": greeting, "level": level}
                got = heard(speaker, inputs, n, holes)
                want = with_own_speaker(program, inputs, n, holes, speaker)
                assert got[0] == want[0] and got[1].tolist() == want[1].tolist()
        assert heard(speaker, inputs, n)[1][0] == (first == 1)


def test_hidden_names_stay_clear_of_the_sketch_s_own() -> None:
    source = SKETCH.replace("var n = 0;", "var n = 0; var speechClock = 5; var speech_x = 1;")
    speaker = speaker_for(compile_source(source, "talk.sks"))
    assert "speechClock" in speaker.program.vars and speaker.program.vars["speechClock"][1] == 5
    assert all(name.startswith("speech__") for name in speaker.texts)


def test_a_text_the_model_cannot_time_is_a_located_error() -> None:
    source = SKETCH.replace('var n = 0;', 'var n = 0; var said = "x";').replace(
        "say(lines[0]);", "say(said);")
    with pytest.raises(SketchError) as err:
        speaker_for(compile_source(source, "talk.sks"))
    text = str(err.value)
    assert text.startswith("talk.sks:") and "cannot time this text" in text


def test_a_sketch_that_does_not_hear_its_speech_has_no_speaker() -> None:
    with pytest.raises(UsageError, match="sayFinished"):
        speaker_for(load("neck"))


def test_durations_come_from_the_recording_and_unheard_texts_from_its_speaking_rate() -> None:
    program = load("qa")
    run = session("qa", 0)
    speaker = speaker_for(program)
    durations = durations_of(program, speaker, run.inputs, run.n_ticks)
    first = program.consts["questions"][0]  # type: ignore[index]
    # 60 ms a character, at least 800 ms (the bundled scenario), said from tick -1
    assert durations[first][0] == max(8, len(first) * 60 // 100 + 1)
    silent = {k: np.zeros(run.n_ticks, bool) if k == FINISHED else v
              for k, v in run.inputs.items()}
    unheard = durations_of(program, speaker, silent, run.n_ticks)
    assert all(d.min() >= 8 for d in unheard.values())  # the simulator's rate and floor


def test_repair_with_the_speech_model_needs_evidence_read_with_it() -> None:
    program = load("storytelling")
    run = session("storytelling", 5)
    plain = evidence_of(program, run.inputs, run.n_ticks, label="s", states=run.states)
    with pytest.raises(UsageError, match="without the speech model"):
        repair(program, [plain.example], speech="model")
    modelled = evidence_of(program, run.inputs, run.n_ticks, label="s", states=run.states,
                           speech="model")
    outcome = repair(program, [modelled.example], speech="model")
    assert outcome.verdict in ("repaired", "kept", "nothing to repair")
    assert outcome.posterior is not None
    assert outcome.posterior.sketch_hash == program.content_hash  # the sketch's, not the rewrite's


RECORDING = Path(__file__).resolve().parents[1] / "recordings" / "storytelling-sim-seed1.jsonl"


def test_the_repair_command_takes_the_speech_model(tmp_path: Path, capsys) -> None:
    from sortsketch.cli import main

    assert main(["repair", "storytelling", str(RECORDING), "--speech", "model", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["verdict"] == "repaired"
    neck = tmp_path / "neck.jsonl"
    assert main(["simulate", "neck", "--seed", "3", "--out", str(neck)]) == 0
    capsys.readouterr()
    assert main(["repair", "neck", str(neck), "--speech", "model"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "sayFinished" in err[0]


def test_held_out_under_own_speech_agrees_with_the_recorded_measure_at_the_reference() -> None:
    from sortsketch.engine.grid import HoleGrid
    from sortsketch.experiments.credit import test_overlap
    from sortsketch.simulation.scenario import bundled_scenario

    program = load("storytelling")
    reference = program.bind(bundled_scenario("storytelling", program).reference)
    at = HoleGrid.of(program).index_of(reference)
    assert at is not None
    recorded = np.array(test_overlap("storytelling", [0, 1, 2]))
    own = np.array(test_overlap("storytelling", [0, 1, 2], "model"))
    # the reference robot made the test traces: hearing its own speech changes nothing
    assert own[at] == recorded[at]
    assert (own != recorded).mean() > 0.2  # elsewhere it does


def test_the_credit_experiment_reports_both_held_out_measures_for_a_speaking_task() -> None:
    from sortsketch.experiments import credit as experiment

    config = experiment.quick(experiment.Config(tasks=("storytelling", "neck"), speech="model"))
    results = experiment.run(replace(config, runs=1, iterations=1, test_traces=2))
    story = results["people"]["plain"]["storytelling"]["credit"]
    assert len(story["own_speech"]["overlap_runs"]) == 1
    assert "own_speech" not in results["people"]["plain"]["neck"]["credit"]
    text = experiment.table(results)
    assert "hearing its own speech" in text
    own_table = text.split("hearing its own speech")[1]
    assert "| plain | storytelling |" in own_table and "| plain | neck |" not in own_table
    with pytest.raises(UsageError, match="speech model must be recorded or model"):
        experiment.Config(speech="shouted")


def test_a_rewrite_past_the_language_s_limits_is_one_line() -> None:
    many = ", ".join(f'"line {k}"' for k in range(250))
    source = SKETCH.replace('const lines = ["one", "two two", "three three three"];',
                            f"const lines = [{many}];")
    with pytest.raises(UsageError, match="breaks a limit") as err:
        speaker_for(compile_source(source, "talk.sks"))
    assert len(str(err.value).splitlines()) == 1


def test_the_speech_benchmark_runs_and_checks_its_answers(tmp_path: Path, capsys) -> None:
    import importlib.util

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "speech.py"
    spec = importlib.util.spec_from_file_location("speech_benchmark", path)
    assert spec is not None and spec.loader is not None
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    out = tmp_path / "speech.json"
    assert bench.main(["--quick", "--out", str(out)]) == 0
    rows = json.loads(out.read_text())
    assert {r["task"] for r in rows} == {"storytelling", "qa"}
    assert all(r["recorded_s"] > 0 and r["model_s"] > 0 for r in rows)
    assert "speaker model (s)" in capsys.readouterr().out


def test_credit_with_the_speech_model_saves_delays_read_as_repair_scored(tmp_path: Path) -> None:
    from sortsketch.cli import main
    from sortsketch.repair.credit import delay_path, load_delay_prior

    post = tmp_path / "post.npz"
    argv = ["repair", "storytelling", str(RECORDING), "--speech", "model",
            "--feedback-model", "credit"]
    assert main([*argv, "--save-posterior", str(post)]) == 0
    saved = load_delay_prior(delay_path(post), tick_ms=100.0)  # read back as the next repair
    assert saved.taps > 0
    from sortsketch.repair.pipeline import load_prior

    assert load_prior(load("storytelling"), post).history[-1]["speech"] == "model"
    again = tmp_path / "again.npz"
    assert main([*argv, "--prior", str(post), "--save-posterior", str(again)]) == 0
    assert load_delay_prior(delay_path(again), tick_ms=100.0).taps > saved.taps
