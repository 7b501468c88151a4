"""Tests of the open-loop simulation (sortsketch.simulation.humans): a bundled scenario's
person with the reference robot, taps off."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from sim_holes import GOOD_HOLES

from sortsketch.engine.interpreter import run_trace
from sortsketch.errors import SortsketchError, UsageError
from sortsketch.language import load
from sortsketch.repair.corrections import overlap
from sortsketch.simulation import Simulation, noisy_truth, simulate, write_simulation
from sortsketch.simulation.humans import sketch_for, truth_changes
from sortsketch.traces import load_trace, read_recording
from sortsketch.traces.sampling import sample_states

TASKS = ("storytelling", "neck", "qa")
SEEDS = range(50)


# What the bundled scenarios' intentions look like: (looking, speaking, tilt).
POSTURE = {
    "engaged": (True, False, "centre"),
    "looking_away": (False, False, "centre"),
    "speaking": (True, True, "centre"),
    "ready": (True, False, "centre"),
    "rest": (True, False, "centre"),
    "left": (True, False, "left"),
    "right": (True, False, "right"),
    "greeting": (True, False, "centre"),
    "finished": (True, False, "centre"),
    "answering": (True, True, "centre"),
    "answering_averted": (False, True, "centre"),
    "holding": (False, False, "centre"),
    "more": (True, True, "centre"),
    "more_averted": (False, True, "centre"),
}


def sims(task: str, seeds: range = SEEDS, sensors: str = "paper") -> list[Simulation]:
    return [simulate(task, np.random.default_rng(seed), sensors=sensors) for seed in seeds]


def mean_overlap(task: str, holes: dict[str, float | bool] | None, n: int = 20,
                 sensors: str = "paper") -> float:
    program = sketch_for(task)
    return float(
        np.mean(
            [
                overlap(run_trace(program, s.inputs, s.n_ticks, holes).states, s.truth)
                for s in sims(task, range(n), sensors)
            ]
        )
    )


def assert_same(a: Simulation, b: Simulation) -> None:
    assert (a.task, a.tick_ms, a.n_ticks) == (b.task, b.tick_ms, b.n_ticks)
    assert a.truth == b.truth and a.intentions == b.intentions
    assert a.inputs.keys() == b.inputs.keys()
    for name in a.inputs:
        assert np.array_equal(a.inputs[name], b.inputs[name]), name


@pytest.mark.parametrize("task", TASKS)
def test_a_seed_fixes_the_whole_simulation(task: str) -> None:
    assert_same(simulate(task, np.random.default_rng(7)), simulate(task, np.random.default_rng(7)))
    other = simulate(task, np.random.default_rng(8))
    assert other.truth != simulate(task, np.random.default_rng(7)).truth


def test_unknown_task_and_bad_tick_are_usage_errors() -> None:
    with pytest.raises(
        UsageError, match="unknown task 'dance' \\(tasks: storytelling, neck, qa\\)"
    ):
        simulate("dance", np.random.default_rng(0))
    with pytest.raises(UsageError, match="positive"):
        simulate("neck", np.random.default_rng(0), tick_ms=0)


@pytest.mark.parametrize("task", TASKS)
def test_inputs_are_the_sketches_inputs_with_their_dtypes_and_no_taps(task: str) -> None:
    program = load(task)
    sim = simulate(task, np.random.default_rng(1))
    assert list(sim.inputs) == list(program.inputs)
    for name, kind in program.inputs.items():
        values = sim.inputs[name]
        assert values.shape == (sim.n_ticks,)
        assert values.dtype == (np.float64 if kind == "number" else np.bool_), name
    assert not sim.inputs["goBackTapped"].any() and not sim.inputs["nextTapped"].any()
    assert len(sim.truth) == sim.n_ticks and set(sim.truth) <= set(program.states)
    assert sim.truth[0] == program.states[0]
    assert sim.intentions[0][0] == 0 and all(name in POSTURE for _, name in sim.intentions)
    times = [t for t, _ in sim.intentions]
    assert times == sorted(times) and all(t % sim.tick_ms == 0 for t in times)


@pytest.mark.parametrize(("task", "changes"), [("storytelling", 5), ("neck", 6), ("qa", 6)])
def test_every_run_stops_after_the_papers_number_of_truth_changes(task: str, changes: int) -> None:
    # paper Sec. IV-B: "the human simulator stopped when it changed the ground truth
    # states 5, 5, 6 times" (neck needs 6: the sketch has six instructions); the runs
    # end 1 s ([open_loop] tail_ms) after the last change
    runs = sims(task)
    assert {len(truth_changes(s.truth)) for s in runs} == {changes}
    assert {s.truth[-1] for s in runs} == {load(task).states[-1]}
    assert {s.n_ticks - truth_changes(s.truth)[-1] for s in runs} == {10}


def test_storytelling_truth_alternates_read_and_wait_until_the_story_ends() -> None:
    for sim in sims("storytelling", range(20)):
        sequence = [sim.truth[0]] + [sim.truth[c] for c in truth_changes(sim.truth)]
        assert sequence[-1] == "stop"
        assert sequence[:-1] == (["read", "wait"] * len(sequence))[: len(sequence) - 1]


@pytest.mark.parametrize(
    ("task", "paper_mean_s", "paper_sd_s"),
    # the paper's 100 traces: 27.02 (SD 5.53), 52.55 (SD 5.05), 61.63 (SD 6.78) s
    [("storytelling", 27.02, 5.53), ("neck", 52.55, 5.05), ("qa", 61.63, 6.78)],
)
def test_durations_are_near_the_papers(task: str, paper_mean_s: float, paper_sd_s: float) -> None:
    lengths = [s.n_ticks * s.tick_ms / 1000 for s in sims(task)]
    assert abs(np.mean(lengths) - paper_mean_s) <= 2.0, np.mean(lengths)
    assert paper_sd_s / 2 <= np.std(lengths, ddof=1) <= paper_sd_s * 1.5, np.std(lengths)


@pytest.mark.parametrize("sensors", ["paper", "realistic"])
def test_sensor_values_follow_the_documented_per_intention_distributions(sensors: str) -> None:
    # condition:        yaw range of |yaw|, voice range (or None if speech)
    expected_yaw = {True: (0, 10), False: (30, 80)}
    for task in ("storytelling", "qa"):
        voiced_fraction = []
        for sim in sims(task, range(10), sensors):
            per_tick = intention_per_tick(sim)
            yaw = np.abs(sim.inputs["faceYawAngle"])
            voice = sim.inputs["voiceLevel"]
            for t, name in enumerate(per_tick):
                looking, speaking_now, _ = POSTURE[name]
                low, high = expected_yaw[looking]
                assert low <= yaw[t] <= high, (task, t, name)
                if not speaking_now:
                    assert -90 <= voice[t] <= -75, (task, t, name)
                else:
                    assert -90 <= voice[t] <= -75 or -65 <= voice[t] <= -45
            speaking = np.array([POSTURE[n][1] for n in per_tick])
            voiced = voice > -70
            assert not voiced[~speaking].any()
            voiced_fraction += voiced[speaking].tolist()
            assert longest_run(~voiced & speaking) <= 4  # pauses of at most 400 ms
        if sensors == "paper":  # values drawn per intention: speech is voiced throughout
            assert np.mean(voiced_fraction) == 1.0
        else:
            assert 0.6 < np.mean(voiced_fraction) < 0.97  # speech mostly voiced, with pauses


def test_neck_tilts_match_the_intention_and_the_truth_advances_after_a_one_second_hold() -> None:
    ranges = {"left": (-40, -15), "centre": (-5, 5), "right": (15, 40)}
    for sim in sims("neck", range(10)):
        tilt = sim.inputs["headTiltAngle"]
        per_tick = intention_per_tick(sim)
        for t, name in enumerate(per_tick):
            low, high = ranges[POSTURE[name][2]]
            assert low <= tilt[t] <= high
        for k, change in enumerate(truth_changes(sim.truth)):
            direction = "left" if k % 2 == 0 else "right"
            assert per_tick[change - 10 : change + 1] == [direction] * 11
            assert per_tick[change - 11] == "ready"


def test_storytelling_ends_the_story_on_the_sixth_sentence_the_speaker_finishes() -> None:
    for sim in sims("storytelling", range(10)):
        ends = np.flatnonzero(sim.inputs["sayFinished"]).tolist()
        assert len(ends) >= 6  # a paused sentence is said again
        stop = sim.truth.index("stop")
        assert stop in ends and sim.truth[stop - 1] in ("read", "wait")
        gaps = np.diff([0, *ends])
        assert gaps.min() >= 1


def test_open_loop_sentences_last_two_point_two_to_three_point_two_seconds() -> None:
    # [open_loop] speech: U(2.2, 3.2) s whatever the sentence's length (our choice: the
    # paper gives only the traces' mean length, 27.02 s); while the story
    # is read undisturbed, one sayFinished follows another that far apart
    gaps = []
    for sim in sims("storytelling", range(10)):
        ends = np.flatnonzero(sim.inputs["sayFinished"]).tolist()
        per_tick = intention_per_tick(sim)
        for a, b in zip(ends, ends[1:], strict=False):
            if set(per_tick[a:b + 1]) == {"engaged"}:
                gaps.append(b - a)
    assert len(gaps) > 10 and min(gaps) >= 22 and max(gaps) <= 33


def test_qa_answers_start_a_reaction_delay_after_the_question_was_spoken() -> None:
    for sim in sims("qa", range(10)):
        ends = np.flatnonzero(sim.inputs["sayFinished"]).tolist()
        changes = truth_changes(sim.truth)
        assert changes[0] == ends[0] + 1  # the greeting's end moves the truth to q1
        previous = "greeting"
        for at, name in sim.intentions:
            start = round(at / sim.tick_ms)
            if previous == "finished":
                assert name in ("answering", "answering_averted")
                heard = [e for e in ends if e <= start]
                assert heard and 5 <= start - heard[-1] <= 11  # [open_loop]: 0.5-1 s
            previous = name


@pytest.mark.parametrize("task", TASKS)
def test_good_holes_reproduce_the_truth_and_the_initial_holes_do_not(task: str) -> None:
    good = mean_overlap(task, GOOD_HOLES[task])
    initial = mean_overlap(task, None)
    assert good > 0.9
    assert initial < 0.6


@pytest.mark.parametrize(
    ("task", "hole", "bad"),
    [
        ("storytelling", "maxEngagedAngle", 5),
        ("storytelling", "minSpeakingLevel", -85),
        ("storytelling", "engagedWindow", 2000),
        ("neck", "minTiltAngle", 20),
        ("neck", "tiltWindow", 0),
        ("qa", "silenceTimeout", 3000),
        ("qa", "minVoiceLevel", -55),
        ("qa", "maxEngagedAngle", 5),
    ],
)
def test_leaving_a_holes_best_region_costs_overlap(task: str, hole: str, bad: float) -> None:
    good = mean_overlap(task, GOOD_HOLES[task], n=10)
    assert mean_overlap(task, {**GOOD_HOLES[task], hole: bad}, n=10) < good - 0.05


def test_only_the_realistic_sensors_pause_speech_so_only_they_punish_no_silence_timeout() -> None:
    # the paper's sensor model has no speech pauses: a silence timeout of 0 costs
    # nothing there; with pauses (our harder benchmark) it ends answers in a pause
    bad = {**GOOD_HOLES["qa"], "silenceTimeout": 0}
    good = mean_overlap("qa", GOOD_HOLES["qa"], n=10, sensors="realistic")
    assert mean_overlap("qa", bad, n=10, sensors="realistic") < good - 0.05
    assert mean_overlap("qa", bad, n=10) > mean_overlap("qa", GOOD_HOLES["qa"], n=10) - 0.01


def test_a_sensor_model_the_simulator_does_not_have_is_a_usage_error() -> None:
    with pytest.raises(UsageError, match=r"^unknown sensor model 'exact' \(models: paper, "
                                         r"realistic\)$"):
        simulate("qa", np.random.default_rng(0), sensors="exact")


def test_noisy_truth_moves_each_change_by_at_most_the_noise_and_keeps_the_states() -> None:
    for sim in sims("storytelling", range(10)) + sims("qa", range(10)):
        changes = truth_changes(sim.truth)
        noisy = noisy_truth(sim, np.random.default_rng(3), noise_ms=2000)
        moved = truth_changes(noisy)
        assert len(noisy) == sim.n_ticks and noisy[0] == sim.truth[0]
        assert [noisy[m] for m in moved] == [sim.truth[c] for c in changes]
        assert max(abs(m - c) for m, c in zip(moved, changes, strict=True)) <= 21
        assert noisy == noisy_truth(sim, np.random.default_rng(3), noise_ms=2000)
    sim = simulate("neck", np.random.default_rng(0))
    shifts = [
        m - c
        for seed in range(20)
        for m, c in zip(
            truth_changes(noisy_truth(sim, np.random.default_rng(seed))),
            truth_changes(sim.truth),
            strict=True,
        )
    ]
    assert min(shifts) < -10 and max(shifts) > 10  # both directions, seconds apart
    assert noisy_truth(sim, np.random.default_rng(0), noise_ms=0) == sim.truth
    with pytest.raises(UsageError, match=">= 0 ms"):
        noisy_truth(sim, np.random.default_rng(0), noise_ms=-1)


@pytest.mark.parametrize("task", TASKS)
def test_a_written_simulation_loads_back_as_exactly_its_inputs(task: str, tmp_path: Path) -> None:
    program = load(task)
    sim = simulate(task, np.random.default_rng(5))
    path = tmp_path / f"{task}.jsonl"
    write_simulation(sim, path, program)
    trace = load_trace(path, program.inputs, program.tick_ms)
    assert trace.n_ticks == sim.n_ticks and trace.states is None  # no robot state stream
    for name in program.inputs:
        assert trace.inputs[name].dtype == sim.inputs[name].dtype
        assert np.array_equal(trace.inputs[name], sim.inputs[name]), name
    recording = read_recording(path)
    assert recording.header["program"] == task and recording.header["tick_ms"] == 100
    assert recording.header["holes"] == {} and recording.header["started"]
    assert sample_states(recording, sim.n_ticks, sim.tick_ms, stream="truth") == sim.truth
    intention = recording.stream("intention")
    assert list(zip(intention.times.tolist(), intention.values, strict=True)) == sim.intentions
    assert "state" not in recording.stream_names
    first = json.loads(path.read_text().splitlines()[1])
    assert first == {"t": 0, "stream": "truth", "value": program.states[0]}


def test_writing_is_byte_identical_per_seed_and_never_overwrites(tmp_path: Path) -> None:
    program = load("qa")
    a, b = tmp_path / "a.jsonl", tmp_path / "b.jsonl"
    write_simulation(simulate("qa", np.random.default_rng(2)), a, program)
    write_simulation(simulate("qa", np.random.default_rng(2)), b, program)
    assert a.read_bytes() == b.read_bytes()
    with pytest.raises(SortsketchError, match="refusing to overwrite"):
        write_simulation(simulate("qa", np.random.default_rng(2)), a, program)


def test_writing_with_a_program_of_other_inputs_is_a_usage_error(tmp_path: Path) -> None:
    sim = simulate("neck", np.random.default_rng(0))
    with pytest.raises(UsageError, match="program qa has inputs faceYawAngle"):
        write_simulation(sim, tmp_path / "x.jsonl", load("qa"))
    assert not (tmp_path / "x.jsonl").exists()


def intention_per_tick(sim: Simulation) -> list[str]:
    starts = [round(t / sim.tick_ms) for t, _ in sim.intentions] + [sim.n_ticks]
    out: list[str] = []
    for k, (_, name) in enumerate(sim.intentions):
        out.extend([name] * (starts[k + 1] - starts[k]))
    return out


def longest_run(mask: np.ndarray) -> int:
    best = run = 0
    for x in mask.tolist():
        run = run + 1 if x else 0
        best = max(best, run)
    return best


# sortsketch simulate --------------------------------------------------------------


@pytest.mark.parametrize("flags", [[], ["--sensors", "paper"], ["--sensors", "realistic"]])
def test_the_simulate_command_draws_with_the_sensor_model_it_is_given(
    flags: list[str], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from sortsketch.cli import main

    sensors = flags[1] if flags else "paper"
    path = tmp_path / "qa.jsonl"
    assert main(["simulate", "qa", "--seed", "3", "--out", str(path), *flags]) == 0
    assert capsys.readouterr().out.rstrip().endswith(f"ground-truth state changes, {sensors} sensors")
    program = load("qa")
    trace = load_trace(path, program.inputs, program.tick_ms)
    want = simulate("qa", np.random.default_rng(3), sensors=sensors)
    other = simulate("qa", np.random.default_rng(3),
                     sensors="realistic" if sensors == "paper" else "paper")
    assert np.array_equal(trace.inputs["voiceLevel"], want.inputs["voiceLevel"])
    assert not np.array_equal(want.inputs["voiceLevel"], other.inputs["voiceLevel"])
    assert read_recording(path).header["simulation"]["sensors"] == sensors


def test_the_simulate_command_refuses_an_unknown_sensor_model_in_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from sortsketch.cli import main

    assert main(["simulate", "qa", "--out", str(tmp_path / "x.jsonl"), "--sensors", "exact"]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err == (
        "sortsketch simulate: error: argument --sensors: invalid choice: 'exact' "
        "(choose from 'paper', 'realistic') (see --help)\n"
    )
    assert not (tmp_path / "x.jsonl").exists()


def test_the_simulate_commands_sensor_models_are_the_simulators() -> None:
    from sortsketch.cli.interop import SENSOR_MODELS as CLI_MODELS
    from sortsketch.simulation.scenario import SENSOR_MODELS

    assert CLI_MODELS == SENSOR_MODELS
