"""Tests of the closed-loop simulated user (sortsketch.simulation.user) with the bundled
scenarios of the three tasks."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from sim_holes import GOOD_HOLES

from sortsketch.errors import UsageError
from sortsketch.language import Program, load
from sortsketch.repair.corrections import implicit_correction, overlap, window_ticks
from sortsketch.simulation import ClosedLoopRun, SimulatedUser, run_closed_loop, user_for_task
from sortsketch.simulation.humans import sketch_for
from sortsketch.simulation.scenario import bundled_scenario, with_settings

TASKS = ("storytelling", "neck", "qa")
SEEDS = range(12)


# The correction window matching how long the user waits before tapping Next:
# the reaction delay (0.7-1.5 s) in storytelling, the patience (1.5-3 s) else.
WINDOW_MS = {"storytelling": 1000.0, "neck": 2000.0, "qa": 2000.0}


def run(task: str, seed: int, holes: dict[str, float | bool] | None = None) -> ClosedLoopRun:
    return run_closed_loop(
        sketch_for(task), user_for_task(task, np.random.default_rng(seed)), holes
    )


def corrected(program: Program, r: ClosedLoopRun, window_ms: float) -> list[str]:
    feedback = [(kind, r.inputs[name].astype(bool)) for name, kind in program.feedback]
    return implicit_correction(r.states, feedback, window_ticks(window_ms, program.tick_ms))


def fired(r: ClosedLoopRun, name: str) -> list[int]:
    return np.flatnonzero(r.inputs[name]).tolist()


def test_construction_checks_its_configuration() -> None:
    rng = np.random.default_rng(0)
    with pytest.raises(UsageError, match="unknown task 'dance'"):
        user_for_task("dance", rng)
    with pytest.raises(UsageError, match="tick must be"):
        user_for_task("neck", rng, tick_ms=-5)
    with pytest.raises(UsageError, match="written for sketch neck, not qa"):
        SimulatedUser(bundled_scenario("neck", load("neck")), rng, program=load("qa"))


@pytest.mark.parametrize("task", TASKS)
def test_sense_gives_every_input_of_the_sketch_with_its_type(task: str) -> None:
    program = load(task)
    user = user_for_task(task, np.random.default_rng(0))
    inputs = user.sense(0)
    assert list(inputs) == list(program.inputs)
    for name, kind in program.inputs.items():
        assert isinstance(inputs[name], float if kind == "number" else bool), name
    assert inputs["nextTapped"] is False and inputs["goBackTapped"] is False


def test_ticks_must_be_sensed_and_observed_in_order() -> None:
    user = user_for_task("neck", np.random.default_rng(0))
    with pytest.raises(ValueError, match="expected tick 0"):
        user.sense(1)
    with pytest.raises(ValueError, match="expected sense\\(0\\) first"):
        user.observe(0, "left1", [])
    user.sense(0)
    with pytest.raises(ValueError, match="unknown state 'nowhere'"):
        user.observe(0, "nowhere", [])
    user.observe(0, "left1", [])
    with pytest.raises(ValueError, match="observe\\(-1\\)"):
        user.observe(-1, "left1", [])


def test_the_speaker_stand_in_queues_utterances_of_60_ms_per_character_at_least_800_ms() -> None:
    user = user_for_task("qa", np.random.default_rng(0))
    # init says 50 characters (3000 ms, ends in tick 30) then 5 (800 ms, queued: ends at 3800 ms)
    user.observe(-1, "greet", [("say", "x" * 50), ("say", "hello")])
    finished = []
    for t in range(60):
        if user.sense(t)["sayFinished"]:
            finished.append(t)
        outputs = [("say", "y" * 20)] if t == 40 else []  # 1200 ms from tick 41: ends at 5300 ms
        user.observe(t, "greet", outputs)
    assert finished == [30, 38, 53]


def test_a_seed_fixes_a_closed_loop_run() -> None:
    for task in TASKS:
        a, b = run(task, 3), run(task, 3)
        assert a.states == b.states and a.truth == b.truth and a.taps == b.taps
        assert all(np.array_equal(a.inputs[n], b.inputs[n]) for n in a.inputs)


def test_storytelling_user_taps_next_a_reaction_delay_after_a_pause_the_robot_missed() -> None:
    # A robot that reads on whatever happens: each disengagement the user
    # notices after 0.7-1.5 s and taps Next (it failed to follow them).
    user = user_for_task("storytelling", np.random.default_rng(4))
    user.observe(-1, "read", [("buttons", "Go back,Next")])
    taps = []
    for t in range(150):
        inputs = user.sense(t)
        assert not inputs["goBackTapped"]
        if inputs["nextTapped"]:
            taps.append(t)
        user.observe(t, "read", [])
    away = round(user.intentions[1][0] / 100)
    assert user.intentions[1][1] in ("looking_away", "speaking")
    assert user.truth()[away - 1 : away + 1] == ["read", "wait"]
    assert away + 7 <= taps[0] <= away + 16
    assert user.taps == len(taps) >= 2


def test_storytelling_user_taps_go_back_after_a_wrong_pause() -> None:
    # The robot pauses on tick 5 while the user listens (engaged for >= 3 s).
    user = user_for_task("storytelling", np.random.default_rng(0))
    user.observe(-1, "read", [("buttons", "Go back,Next")])
    state, taps = "read", []
    for t in range(25):
        inputs = user.sense(t)
        if inputs["goBackTapped"]:
            taps.append(t)
            state = "read"
        assert not inputs["nextTapped"]
        state = "wait" if t == 5 else state
        user.observe(t, state, [])
    assert len(taps) == 1 and 5 + 7 <= taps[0] <= 5 + 16
    assert set(user.truth()) == {"read"}


def test_no_taps_without_buttons() -> None:
    user = user_for_task("storytelling", np.random.default_rng(4))
    user.observe(-1, "read", [])  # no buttons(...) output
    for t in range(150):
        inputs = user.sense(t)
        assert not inputs["nextTapped"] and not inputs["goBackTapped"]
        user.observe(t, "read", [])


def test_neck_user_tilts_as_instructed_then_taps_next_when_the_robot_does_not_advance() -> None:
    user = user_for_task("neck", np.random.default_rng(1))
    init = [("buttons", "Go back,Next"), ("show", "Tilt your head LEFT"), ("say", "x" * 20)]
    user.observe(-1, "left1", init)  # speech ends at 1200 ms; reaction 0.7-1.5 s
    tilt, next_at = [], None
    for t in range(120):
        inputs = user.sense(t)
        tilt.append(inputs["headTiltAngle"])
        if inputs["nextTapped"] and next_at is None:
            next_at = t
        user.observe(t, "left1", [])
    start = next(t for t, a in enumerate(tilt) if a < -10)
    assert 12 + 7 <= start <= 12 + 16
    assert all(-40 <= a <= -15 for a in tilt[start : start + 30])
    assert all(-5 <= a <= 5 for a in tilt[:start])
    truth = user.truth()
    assert truth.index("right1") == start + 10  # held one second
    assert next_at is not None and start + 10 + 15 <= next_at <= start + 10 + 31


@pytest.mark.parametrize("task", TASKS)
def test_initial_holes_draw_corrective_taps_and_good_holes_few(task: str) -> None:
    initial = [run(task, seed).taps for seed in SEEDS]
    good = [run(task, seed, GOOD_HOLES[task]).taps for seed in SEEDS]
    assert np.mean(initial) >= 4
    assert np.mean(good) <= 1 and np.mean(good) < np.mean(initial) / 4


@pytest.mark.parametrize("task", TASKS)
def test_implicit_correction_moves_the_robots_trace_toward_the_users_truth(task: str) -> None:
    program = sketch_for(task)
    raw, fixed = [], []
    for seed in SEEDS:
        r = run(task, seed)
        assert len(r.truth) == r.n_ticks
        raw.append(overlap(r.states, r.truth))
        fixed.append(overlap(corrected(program, r, WINDOW_MS[task]), r.truth))
    assert np.mean(fixed) > np.mean(raw) + 0.05
    assert np.mean(fixed) > 0.85


def test_go_back_taps_undo_early_moves_in_qa() -> None:
    # Holes that make the robot move on at the first silent tick: the user
    # taps Go back while still answering, and correction repairs those runs.
    early = {**GOOD_HOLES["qa"], "silenceTimeout": 0, "engagedWindow": 0}
    program = sketch_for("qa")
    backs, raw, fixed = 0, [], []
    for seed in range(6):
        r = run("qa", seed, early)
        backs += len(fired(r, "goBackTapped"))
        raw.append(overlap(r.states, r.truth))
        fixed.append(overlap(corrected(program, r, WINDOW_MS["qa"]), r.truth))
    assert backs >= 6
    assert np.mean(fixed) > np.mean(raw) + 0.03


@pytest.mark.parametrize("task", TASKS)
def test_good_holes_follow_the_user_and_the_run_ends_in_the_final_state(task: str) -> None:
    r = run(task, 2, GOOD_HOLES[task])
    final = load(task).states[-1]
    assert overlap(r.states, r.truth) > 0.9
    assert r.states[-20:] == [final] * 20 and r.truth[-1] == final


def test_done_at_the_duration_cap() -> None:
    user = user_for_task("neck", np.random.default_rng(0), max_ms=1000)
    for t in range(10):
        user.sense(t)
        user.observe(t, "left1", [])
        assert user.done(t) == (t == 9)


@pytest.mark.parametrize("task", TASKS)
def test_the_closed_loop_user_keeps_the_files_timing_and_the_open_loop_gets_the_papers(
    task: str,
) -> None:
    # [open_loop] only sets up the Fig. 5 traces: a session's person has no stop rule,
    # speaks 60 ms a character, and pauses the story as often as they like
    scenario = user_for_task(task, np.random.default_rng(0)).scenario
    person = scenario.open_loop
    assert person is not None
    assert scenario.stop_changes is None and scenario.utterance is None
    assert person.stop_changes == {"storytelling": 5, "neck": 6, "qa": 6}[task]
    assert person.tail_ms == 1000.0 and person.reference == scenario.reference
    if task == "storytelling":
        assert scenario.intentions["engaged"].times is None
        assert person.intentions["engaged"].times == 3
        assert person.utterance is not None
        assert (person.utterance.low, person.utterance.high) == (2200.0, 3200.0)
    r = run(task, 0, GOOD_HOLES[task])
    assert r.states[-1] == load(task).states[-1]  # the session runs to its final state


# people as the paper saw them (scenario version 3) ---------------------------------------

# a Q&A robot that moves on at any silence while the person looks its way: it skips ahead
# in the middle of answers (the speech pauses), which a person undoes with Go back
SKIPPING_QA = {"minVoiceLevel": -70, "voiceWindow": 0, "silenceTimeout": 0, "maxEngagedAngle": 45,
               "engagedWindow": 0, "minDisengagedAngle": 50, "disengagedTimeout": 0}


def qa_run(settings: dict, seed: int, holes: dict | None = None, **options: object
           ) -> ClosedLoopRun:
    program = load("qa")
    scenario = with_settings(bundled_scenario("qa", program), program, settings)
    user = SimulatedUser(scenario, np.random.default_rng(seed), program=program, **options)
    return run_closed_loop(program, user, holes)


def taps_of(settings: dict, name: str) -> int:
    return sum(len(fired(qa_run(settings, seed, SKIPPING_QA), name)) for seed in range(5))


def test_a_person_who_goes_along_with_a_skip_taps_no_go_back() -> None:
    assert taps_of({}, "goBackTapped") > 20
    assert taps_of({"feedback": {"go_along": 1.0}}, "goBackTapped") == 0
    half = taps_of({"feedback": {"go_along": 0.5}}, "goBackTapped")
    assert 0 < half < taps_of({}, "goBackTapped")


def test_a_per_button_miss_misses_only_that_buttons_taps() -> None:
    assert taps_of({"feedback": {"miss": {"back": 1.0}}}, "goBackTapped") == 0
    # Next taps are still made: the initial holes never move on, so every question needs one
    program = load("qa")
    assert qa_run({"feedback": {"miss": {"back": 1.0}}}, 0).taps == 5
    assert qa_run({"feedback": {"miss": {"next": 1.0}}}, 0).taps == 0
    assert len(program.feedback) == 2


def neck_next_delays(settings: dict) -> list[int]:
    """Ticks from each change of the neck person's wish to their Next tap (initial holes:
    the robot never sees a tilt), with a patience of exactly 2 s."""
    from dataclasses import replace

    from sortsketch.simulation.humans import truth_changes
    from sortsketch.simulation.scenario import Duration

    program = load("neck")
    scenario = replace(bundled_scenario("neck", program), patience=Duration(2000, 2000))
    scenario = with_settings(scenario, program, settings)
    r = run_closed_loop(program, SimulatedUser(scenario, np.random.default_rng(0),
                                               program=program))
    taps = fired(r, "nextTapped")
    changes = truth_changes(r.truth)
    assert len(taps) == len(changes) == 6
    return [tap - change for tap, change in zip(taps, changes, strict=True)]


def test_a_late_person_taps_later_and_an_early_one_before_their_patience_runs_out() -> None:
    # a tap decided after tick t fires on t + 1; the patience is 20 ticks
    assert neck_next_delays({}) == [20] * 6
    late = {"feedback": {"late": {"probability": 1.0, "ms": 2000}}}
    assert neck_next_delays(late) == [40] * 6
    early = {"feedback": {"early": {"probability": 1.0, "ms": 0}}}
    assert neck_next_delays(early) == [1] * 6


def nan_runs(values: np.ndarray) -> list[int]:
    runs, length = [], 0
    for gone in np.isnan(values):
        if gone:
            length += 1
        elif length:
            runs.append(length)
            length = 0
    return runs + ([length] if length else [])


def test_out_of_view_makes_the_face_inputs_nan_for_whole_episodes() -> None:
    away = {"person": {"out_of_view": {"per_min": 6, "ms": 1500}}}
    r = qa_run(away, 3)
    runs = nan_runs(r.inputs["faceYawAngle"])
    assert len(runs) >= 2  # about six a minute
    assert all(n % 15 == 0 for n in runs)  # 1.5 s each (two may follow one another)
    assert not np.isnan(r.inputs["voiceLevel"]).any()  # the microphone still hears them
    assert not np.isnan(qa_run({}, 3).inputs["faceYawAngle"]).any()
    # the paper's sensor model has nobody leave the view
    assert not np.isnan(qa_run(away, 3, sensors="paper").inputs["faceYawAngle"]).any()


def test_a_noisier_room_and_jitter_spread_the_readings() -> None:
    quiet = qa_run({}, 0, GOOD_HOLES["qa"]).inputs
    noisy = qa_run({"person": {"background_db": {"voiceLevel": [-60, -60]},
                               "jitter": {"faceYawAngle": 5}}}, 0, GOOD_HOLES["qa"]).inputs
    assert quiet["voiceLevel"].min() < -75 and noisy["voiceLevel"].min() > -60.1  # powers add
    # looking: |yaw| <= 10; away: 30-80; jitter of N(0, 5) fills the gap between them
    between = lambda yaw: int(((np.abs(yaw) > 10) & (np.abs(yaw) < 30)).sum())  # noqa: E731
    assert between(quiet["faceYawAngle"]) == 0 and between(noisy["faceYawAngle"]) > 10


def test_every_behaviour_on_is_fixed_by_the_seed_and_all_off_changes_nothing() -> None:
    on = {"feedback": {"go_along": 0.5, "late": {"probability": 0.5, "ms": [1000, 3000]},
                       "early": {"probability": 0.5, "ms": [0, 500]}, "miss": {"back": 0.2}},
          "person": {"out_of_view": {"per_min": 2, "ms": [1000, 5000]},
                     "background_db": {"voiceLevel": [-78, -62]},
                     "jitter": {"faceYawAngle": 5}}}
    a, b = qa_run(on, 4, SKIPPING_QA), qa_run(on, 4, SKIPPING_QA)
    assert a.states == b.states and a.truth == b.truth and a.taps == b.taps
    for name in a.inputs:
        assert np.array_equal(a.inputs[name], b.inputs[name], equal_nan=True), name
    assert qa_run(on, 5, SKIPPING_QA).inputs["voiceLevel"].tolist() != a.inputs["voiceLevel"].tolist()
    off = {"feedback": {"go_along": 0.0, "late": {"probability": 0.0, "ms": 1000},
                        "early": {"probability": 0.0, "ms": 0}, "miss": {"back": 0.0}},
           "person": {"out_of_view": {"per_min": 0, "ms": 1000}}}
    plain, zero = qa_run({}, 4, SKIPPING_QA), qa_run(off, 4, SKIPPING_QA)
    assert plain.states == zero.states and plain.taps == zero.taps
    assert np.array_equal(plain.inputs["voiceLevel"], zero.inputs["voiceLevel"])


def test_the_named_behaviours_apply_to_both_tasks_and_unknown_names_are_refused() -> None:
    from sortsketch.simulation.behaviours import BEHAVIOURS, PEOPLE_MODELS, with_behaviours

    assert PEOPLE_MODELS["paper"] == tuple(BEHAVIOURS)
    for task in ("neck", "qa"):
        program = load(task)
        scenario = with_behaviours(bundled_scenario(task, program), program, list(BEHAVIOURS))
        assert scenario.go_along == 0.5 and scenario.out_of_view is not None
        assert set(scenario.jitter) <= set(program.inputs)
    neck = with_behaviours(bundled_scenario("neck", load("neck")), load("neck"), ["noisy_room"])
    assert dict(neck.background_db) == {} and dict(neck.jitter) == {"headTiltAngle": 5.0}
    with pytest.raises(UsageError, match=r"^unknown behaviour 'shy' \(behaviours: go_along, "
                                         r"late, early, out_of_view, noisy_room\)$"):
        with_behaviours(neck, load("neck"), ["shy"])


def test_a_wrong_tap_is_undone_with_the_other_button_not_a_cascade() -> None:
    # With the initial holes the Q&A robot never moves on by itself (but from greet to
    # q1), so every Go back is a due Next tapped wrong: about the `wrong` rate of all
    # taps. Once the person took the step back their own tap caused (or the robot's own
    # step from greet to q1 that falls short of their wish) for the robot going wrong,
    # Go back followed Go back (about 70 % of the taps here).
    program = sketch_for("qa")
    scenario = replace(bundled_scenario("qa", program), wrong=0.3)
    back = nxt = 0
    for seed in range(8):
        user = SimulatedUser(scenario, np.random.default_rng(seed), program=program)
        r = run_closed_loop(program, user, program.initial_holes())
        back += int(r.inputs["goBackTapped"].sum())
        nxt += int(r.inputs["nextTapped"].sum())
        assert r.states[-1] == "end"
    assert 0.15 <= back / (back + nxt) <= 0.45, (back, nxt)


def test_a_step_the_persons_tap_caused_or_one_short_of_their_wish_asks_for_next() -> None:
    # The robot follows the person's wish a tick late, until they want q2. Then it waits
    # for their Next, answers it by going back to greet (a sketch bug), and 5 ticks later
    # steps to q1 on its own: still behind, so the person taps Next, not Go back.
    user = user_for_task("qa", np.random.default_rng(0))
    user.observe(-1, "greet", [("buttons", "Go back,Next"), ("say", "Hello, shall we talk?")])
    state, tapped_at, taps = "greet", None, []
    for t in range(2000):
        inputs = user.sense(t)
        if inputs["nextTapped"] or inputs["goBackTapped"]:
            taps.append("next" if inputs["nextTapped"] else "back")
            if tapped_at is None:
                tapped_at, state = t, "greet"
        if len(taps) == 2:
            break
        if tapped_at is None and user.truth() and user.truth()[-1] != "q2":
            state = user.truth()[-1]
        elif tapped_at is not None and t == tapped_at + 5:
            state = "q1"
        user.observe(t, state, [])
    assert taps == ["next", "next"]
