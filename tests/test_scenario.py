"""Tests of scenario files (sortsketch.simulation.scenario) and of the generic simulated
person they drive, on sketches other than the bundled three."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from sortsketch.cli import main
from sortsketch.errors import SortsketchError
from sortsketch.language import Program, compile_source, load
from sortsketch.simulation import SimulatedUser, run_closed_loop
from sortsketch.simulation.scenario import (
    Duration,
    OutOfView,
    Sometimes,
    bundled_scenario,
    bundled_scenario_names,
    bundled_scenario_text,
    load_scenario,
    parse_scenario,
    scenario_template,
    sensor_inputs,
    with_sensor_model,
    with_settings,
)

LAMP = """
program lamp;
tick 100;
states "off", "on", "done";
input distance: number;
input pressed: bool;
input goBackTapped: event;
input nextTapped: event;
output buttons: string;
feedback goBackTapped: back;
feedback nextTapped: next;
hole near ~ uniform(0, 3, step=0.5) = 0.5;
let close = debounce(distance < near, 300);
var rounds = 0;
init { buttons("Go back,Next"); }
transition {
  if (curState == "off") { if (close || nextTapped) { return "on"; } }
  else if (curState == "on") {
    if (goBackTapped) { return "off"; }
    if (!close || nextTapped) { rounds = rounds + 1; if (rounds >= 3) { buttons(""); return "done"; } return "off"; }
  }
}
"""

LAMP_SCENARIO = """
format = "sortsketch-scenario"
version = 1
start = "far"
max_s = 60
final = ["done"]
accept_final = true

[inputs.distance]
uniform = [2.5, 4]

[inputs.pressed]
probability = 0.0

[intentions.far]
want = "off"
duration_ms = [2000, 3000]
next = "near"

[intentions.near]
want = "on"
duration_ms = [2000, 3000]
next = "far"
inputs.distance = { uniform = [0.2, 1] }
"""


def lamp() -> Program:
    return compile_source(LAMP, "lamp.sks")


def test_the_bundled_scenarios_are_one_per_bundled_task_and_check_against_their_sketch() -> None:
    assert bundled_scenario_names() == ["neck", "qa", "storytelling"]
    for name in bundled_scenario_names():
        scenario = bundled_scenario(name, load(name))
        assert scenario.program == name and scenario.start in scenario.intentions
        for intention in scenario.intentions.values():
            assert set(intention.inputs) == set(sensor_inputs(load(name)))


# mutation of the lamp scenario -> the whole expected message
BAD = [
    (("format = \"sortsketch-scenario\"", "format = \"other\""),
     "s.toml:1: error: not a scenario: format must be \"sortsketch-scenario\""),
    (("version = 1", "version = 7"),
     "s.toml:2: error: scenario version 7 is not supported (this sortsketch reads versions 1, 2, 3)"),
    (("[inputs.distance]", "[inputs.distanse]"),
     "s.toml:8: error: unknown input 'distanse': sketch lamp has distance, pressed "
     "(did you mean distance?)"),
    (("uniform = [2.5, 4]", "uniform = [4, 2.5]"),
     "s.toml:9: error: uniform needs LOW <= HIGH, not [4, 2.5]"),
    (("uniform = [2.5, 4]", "normal = [1, -2]"),
     "s.toml:9: error: normal needs a standard deviation >= 0, not -2"),
    (("uniform = [2.5, 4]", "uniform = [2.5, inf]"),
     "s.toml:9: error: uniform must be finite, not inf"),
    (("probability = 0.0", "probability = 1.5"),
     "s.toml:12: error: probability must be a probability in [0, 1], not 1.5"),
    (("want = \"on\"", "want = \"bright\""),
     "s.toml:20: error: want 'bright' is not a state of lamp (off, on, done)"),
    (("final = [\"done\"]", "final = [\"finished\"]"),
     "s.toml:5: error: final state 'finished' is not a state of lamp (off, on, done)"),
    (("next = \"near\"", "next = \"nearby\""),
     "s.toml:17: error: unknown intention 'nearby' (intentions: far, near)"),
    (("next = \"near\"", "next = { near = 0.5, far = 0.4 }"),
     "s.toml:17: error: next's probabilities must add up to 1, not 0.9"),
    (("inputs.distance = { uniform = [0.2, 1] }", "inputs.distance = { uniform = [0.2] }"),
     "s.toml:23: error: uniform must be a list of two numbers, not [0.2]"),
    (("inputs.distance = { uniform = [0.2, 1] }", "inputs.nextTapped = true"),
     "s.toml:23: error: input nextTapped is a feedback tap: the person's taps fill it"),
    (("inputs.distance = { uniform = [0.2, 1] }", "inputs.distance = { gamma = [1, 2] }"),
     "s.toml:23: error: unknown distribution key 'gamma' (keys: choice, mirror, missing, "
     "normal, pauses, probability, uniform)"),
    (("duration_ms = [2000, 3000]\nnext = \"far\"", "duration_ms = [3000, 2000]\nnext = \"far\""),
     "s.toml:21: error: a duration must have 0 <= LOW <= HIGH <= 24 h, not [3000, 2000]"),
    (("start = \"far\"", "start = far"), "s.toml:3: error: not valid TOML: Invalid value"),
    (("[inputs.pressed]\nprobability = 0.0\n", ""),
     "s.toml:12: error: intention 'far' gives no distribution for input pressed "
     "(give one here or in [inputs])"),
]


@pytest.mark.parametrize(("change", "message"), BAD, ids=[m.split("error: ")[1][:40] for _, m in BAD])
def test_a_bad_scenario_is_one_located_line(change: tuple[str, str], message: str) -> None:
    old, new = change
    assert LAMP_SCENARIO.count(old) >= 1
    with pytest.raises(SortsketchError) as caught:
        parse_scenario(LAMP_SCENARIO.replace(old, new, 1).lstrip("\n"), lamp(), "s.toml")
    assert str(caught.value) == message


def test_a_scenario_file_is_read_within_the_limits_and_errors_name_it(tmp_path: Path) -> None:
    with pytest.raises(SortsketchError, match="no such file"):
        load_scenario(tmp_path / "none.toml", lamp())
    (tmp_path / "bin.toml").write_bytes(b"\xff\xfe")
    with pytest.raises(SortsketchError, match="bin.toml: error: not UTF-8 text"):
        load_scenario(tmp_path / "bin.toml", lamp())
    with pytest.raises(SortsketchError, match="is a directory, not a scenario"):
        load_scenario(tmp_path, lamp())


@pytest.mark.parametrize("sketch", ["storytelling", "neck", "qa", "neck-reference"])
def test_the_starting_scenario_reads_back_with_a_section_per_input(sketch: str) -> None:
    program = load(sketch)
    text = scenario_template(program)
    scenario = parse_scenario(text, program, "new.toml")
    data = tomllib.loads(text)
    assert set(data["inputs"]) == set(sensor_inputs(program))
    assert set(scenario.intentions) == {"first", "second"}
    run = run_closed_loop(program, SimulatedUser(scenario, np.random.default_rng(0),
                                                 program=program))
    assert run.n_ticks > 0


def test_the_person_follows_the_scenario_and_taps_until_the_holes_are_repaired() -> None:
    program = lamp()
    scenario = parse_scenario(LAMP_SCENARIO, program)
    runs = [run_closed_loop(program, SimulatedUser(scenario, np.random.default_rng(s),
                                                   program=program)) for s in range(4)]
    assert all(r.taps >= 1 for r in runs) and sum(r.taps for r in runs) >= 6  # near=0.5 misses
    good = [run_closed_loop(program, SimulatedUser(scenario, np.random.default_rng(s),
                                                   program=program), {"near": 2.0})
            for s in range(4)]
    assert all(r.taps == 0 for r in good)
    assert all(r.states[-1] == "done" and r.truth[-1] == "done" for r in good)
    for r in good:  # the sensors read what each intention says
        for at, name in r.intentions:
            t = round(at / 100)
            low, high = (0.2, 1) if name == "near" else (2.5, 4)
            assert low <= r.inputs["distance"][t] <= high


def one_intention(distance: str) -> str:
    """A person who does one thing for 30 s, the distance drawn from ``distance``."""
    return (
        'format = "sortsketch-scenario"\nversion = 1\nmax_s = 30\n'
        "[inputs.pressed]\nprobability = 0.0\n"
        f"[intentions.only]\ninputs.distance = {{ {distance} }}\n"
    )


def draws(distance: str, seed: int = 1) -> np.ndarray:
    program = lamp()
    scenario = parse_scenario(one_intention(distance), program)
    user = SimulatedUser(scenario, np.random.default_rng(seed), program=program, taps=False)
    return run_closed_loop(program, user, {"near": 0.0}).inputs["distance"]


def test_distributions_constant_nan_normal_choice_missing_and_mirror() -> None:
    assert len(draws("uniform = [0, 0]")) == 300
    assert np.isnan(draws("uniform = [0, 0], missing = 1.0")).all()
    assert np.isnan(draws("choice = [nan]")).all()
    assert set(draws("choice = [1, 2, 3]").tolist()) == {1.0, 2.0, 3.0}
    normal = draws("normal = [10, 1]")
    assert 9.7 < normal.mean() < 10.3 and 0.8 < normal.std() < 1.2
    missing = draws("uniform = [3, 4], missing = 0.25")
    assert 0.15 < np.isnan(missing).mean() < 0.35
    sides = set()
    for seed in range(8):  # one side per episode; both sides over episodes
        mirrored = draws("uniform = [3, 4], mirror = true", seed)
        assert np.all((np.abs(mirrored) >= 3) & (np.abs(mirrored) <= 4))
        assert len(set(np.sign(mirrored).tolist())) == 1
        sides.add(float(np.sign(mirrored[0])))
    assert sides == {-1.0, 1.0}


def test_pauses_interrupt_a_signal_and_are_followed_by_a_plain_tick() -> None:
    far = draws("uniform = [3, 4], pauses = { probability = 0.2, ms = [100, 300], "
                "value = { uniform = [9, 10] } }")
    paused = far >= 9
    assert 0.05 < paused.mean() < 0.6
    runs, run = [], 0
    for p in paused.tolist():
        if p:
            run += 1
        elif run:
            runs.append(run)
            run = 0
    assert runs and max(runs) <= 3


def lamp_run(feedback: str, seed: int = 0) -> object:
    program = lamp()
    text = LAMP_SCENARIO.replace("[inputs.distance]", f"[feedback]\n{feedback}\n\n[inputs.distance]")
    user = SimulatedUser(parse_scenario(text, program), np.random.default_rng(seed), program=program)
    return run_closed_loop(program, user)


def test_missed_and_wrong_taps() -> None:
    plain = lamp_run("miss = 0.0")
    assert plain.inputs["nextTapped"].sum() >= 2 and plain.inputs["goBackTapped"].sum() == 0
    assert lamp_run("miss = 1.0").taps == 0
    wrong = lamp_run("wrong = 1.0")  # every Next the person means becomes a Go back
    assert wrong.inputs["goBackTapped"].sum() >= 2


def test_no_buttons_no_taps() -> None:
    program = compile_source(LAMP.replace('init { buttons("Go back,Next"); }', "init { }"), "lamp.sks")
    scenario = parse_scenario(LAMP_SCENARIO, program)
    r = run_closed_loop(program, SimulatedUser(scenario, np.random.default_rng(0), program=program))
    assert r.taps == 0 and not math.isnan(r.inputs["distance"][0])


def test_cli_scenario_new_writes_a_scenario_that_checks_and_refuses_to_overwrite(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    sketch = tmp_path / "lamp.sks"
    sketch.write_text(LAMP)
    out = tmp_path / "lamp.toml"
    assert main(["scenario", "new", str(sketch), "--out", str(out)]) == 0
    assert "2 inputs and two intentions" in capsys.readouterr().out
    assert main(["scenario", "check", str(sketch), str(out)]) == 0
    assert "ok: a person for lamp, 2 intentions" in capsys.readouterr().out
    assert main(["scenario", "new", str(sketch), "--out", str(out)]) == 2
    assert capsys.readouterr().err == f"sortsketch: error: {out}: exists; not overwritten " \
                                      "(--force replaces it)\n"
    out.write_text(LAMP_SCENARIO.replace('want = "on"', 'want = "bright"').lstrip("\n"))
    assert main(["scenario", "check", str(sketch), str(out)]) == 2
    assert capsys.readouterr().err == (f"{out}:20: error: want 'bright' is not a state of lamp "
                                       "(off, on, done)\n")


def test_a_bundled_scenario_is_text_a_user_can_copy() -> None:
    text = bundled_scenario_text("storytelling")
    assert text.startswith("# The storytelling listener")
    with pytest.raises(SortsketchError, match="no bundled scenario 'dance'"):
        bundled_scenario_text("dance")


def test_the_documented_example_scenario_checks_against_the_greeter_template() -> None:
    from sortsketch.templates import template_files

    doc = (Path(__file__).resolve().parent.parent / "docs" / "scenarios.md").read_text()
    start = doc.index("```toml\n") + len("```toml\n")
    text = doc[start : doc.index("```", start)]
    files = template_files("greeter", "greeter")
    program = compile_source(files["greeter.sks"], "greeter.sks")
    scenario = parse_scenario(text, program, "docs/scenarios.md")
    assert list(scenario.intentions) == ["away", "arrive", "answer", "leave"]
    run = run_closed_loop(program, SimulatedUser(scenario, np.random.default_rng(0),
                                                 program=program))
    assert run.taps >= 1 and run.states[-1] == "goodbye"


STEPS = """
program steps;
tick 100;
states "one", "two", "three";
input level: number;
input sayFinished: event;
input goBackTapped: event;
input nextTapped: event;
output say: string;
output buttons: string;
feedback goBackTapped: back;
feedback nextTapped: next;
hole high ~ uniform(0, 10, step=1) = 5;
let up = debounce(level > high, 500);
init { buttons("Go back,Next"); say("xxxxxxxxxxxxxxxxxxxx"); }
transition {
  if (curState == "one") { if (up || nextTapped) { say("yyyyyyyyyyyyyyy"); return "two"; } }
  else if (curState == "two") { if (goBackTapped) { return "one"; } if (up || nextTapped) { return "three"; } }
}
"""


def steps_run(scenario_text: str, holes: dict[str, float] | None = None, seed: int = 0) -> object:
    program = compile_source(STEPS, "steps.sks")
    scenario = parse_scenario(scenario_text, program, "steps.toml")
    user = SimulatedUser(scenario, np.random.default_rng(seed), program=program)
    return run_closed_loop(program, user, holes)


STEPS_SCENARIO = """
format = "sortsketch-scenario"
version = 1
start = "listen"
max_s = 40
[inputs.level]
uniform = [0, 1]
[intentions.listen]            # until the robot's first sentence is over
until = "spoken"
delay_ms = 0
next = "ready"
[intentions.ready]             # until the robot, where wanted, has stopped speaking
until = "asked"
delay_ms = 500
next_by_state = { one = "push", two = "push" }
[intentions.push]
want = "next"
want_after_ms = 1000
duration_ms = 2000
next = "ready"
back_taps = false
inputs.level = { uniform = [8, 9] }
"""


def test_until_spoken_asked_next_by_state_and_want_after() -> None:
    r = steps_run(STEPS_SCENARIO, {"high": 7.0})
    starts = {name: [] for name in ("listen", "ready", "push")}
    for at, name in r.intentions:
        starts[name].append(round(at / 100))
    said = np.flatnonzero(r.inputs["sayFinished"]).tolist()
    assert said[0] == 12  # 20 characters: 1200 ms from the start
    assert starts["ready"][0] == said[0] + 1  # spoken, no delay: the next tick
    assert starts["push"][0] == starts["ready"][0] + 5 + 1  # asked, 500 ms later, next tick
    first_change = r.truth.index("two")
    assert first_change == starts["push"][0] + 10  # want "next" 1000 ms into the push
    assert r.states[-1] == "three"  # level stays high: the robot runs on to the end


def test_times_caps_an_intentions_visits_and_its_last_lasts_to_the_end() -> None:
    text = STEPS_SCENARIO.replace("back_taps = false", "back_taps = false\ntimes = 1")
    r = steps_run(text, {"high": 7.0})
    assert [name for _, name in r.intentions].count("push") == 1
    assert r.intentions[-1][1] == "push"  # never left, so never wanted more than "two"
    assert r.truth[-1] == "two" and r.states[-1] == "three" and r.taps == 0


def test_back_taps_off_while_the_person_is_already_doing_the_next_step() -> None:
    # the robot moves on 500 ms into a push, before the person's hold is over; with
    # back_taps (and a longer hold) the person taps Go back meanwhile
    quiet = steps_run(STEPS_SCENARIO.replace("want_after_ms = 1000", "want_after_ms = 1900"),
                      {"high": 2.0})
    assert quiet.inputs["goBackTapped"].sum() == 0
    eager = steps_run(STEPS_SCENARIO.replace("back_taps = false", "back_taps = true")
                      .replace("want_after_ms = 1000", "want_after_ms = 1900"), {"high": 2.0})
    assert eager.inputs["goBackTapped"].sum() >= 1


LAMP_OPEN_LOOP = LAMP_SCENARIO.replace("version = 1", "version = 2") + """
[open_loop]
changes = 3
tail_ms = 500
max_s = 50
intentions.near = { duration_ms = 1000 }
"""


def test_open_loop_settings_replace_the_files_for_the_open_loop_runs_only() -> None:
    from sortsketch.simulation import simulate_scenario
    from sortsketch.simulation.humans import truth_changes

    program = lamp()
    scenario = parse_scenario(LAMP_OPEN_LOOP, program, "s.toml")
    person = scenario.open_loop
    assert person is not None and person.open_loop is None
    assert (person.stop_changes, person.tail_ms, person.max_ms) == (3, 500.0, 50_000.0)
    assert (scenario.stop_changes, scenario.max_ms) == (None, 60_000.0)  # closed loop: as written
    assert scenario.intentions["near"].duration.high == 3000
    assert person.intentions["near"].duration.low == person.intentions["near"].duration.high == 1000
    assert person.intentions["far"] == scenario.intentions["far"]
    for seed in range(5):
        sim = simulate_scenario(program, scenario, np.random.default_rng(seed))
        changes = truth_changes(sim.truth)
        assert len(changes) == 3 and sim.n_ticks == changes[-1] + 5  # 500 ms after the third
        nears = [round(at / 100) for at, name in sim.intentions if name == "near"]
        assert all(sim.intentions[k + 1][0] - sim.intentions[k][0] == 1000
                   for k, (_, name) in enumerate(sim.intentions[:-1]) if name == "near")
        assert nears
    closed = run_closed_loop(program, SimulatedUser(scenario, np.random.default_rng(0),
                                                    program=program), {"near": 2.0})
    assert len(truth_changes(closed.truth)) > 3  # the closed loop runs on to "done"


def test_without_open_loop_the_open_loop_runs_are_the_scenario_itself() -> None:
    from sortsketch.simulation import simulate_scenario

    program = lamp()
    scenario = parse_scenario(LAMP_SCENARIO, program)
    assert scenario.open_loop is None
    sim = simulate_scenario(program, scenario, np.random.default_rng(0))
    user = SimulatedUser(scenario, np.random.default_rng(0), program=program, taps=False)
    run = run_closed_loop(program, user, scenario.reference)
    assert sim.truth == run.truth and sim.n_ticks == run.n_ticks


# mutation of LAMP_OPEN_LOOP -> the whole expected message
BAD_OPEN_LOOP = [
    (("version = 2", "version = 1"), "s.toml:25: error: open_loop needs version = 2"),
    (("changes = 3", "changes = 0"),
     "s.toml:26: error: changes must be a whole number >= 1, not 0"),
    (("changes = 3", "changes = 2.5"),
     "s.toml:26: error: changes must be a whole number >= 1, not 2.5"),
    (("tail_ms = 500", "tail_ms = [500, 900]"), "s.toml:27: error: tail_ms must be one number of ms"),
    (("max_s = 50", "stop = 50"),
     "s.toml:28: error: unknown key 'stop' in [open_loop] (keys: changes, intentions, max_s, "
     "speech, start, tail_ms)"),
    (("max_s = 50", "max_s = -1"), "s.toml:28: error: max_s must be in (0, 86400], not -1"),
    (("intentions.near = { duration_ms = 1000 }", "intentions.nearby = { duration_ms = 1000 }"),
     "s.toml:29: error: [open_loop] changes intention 'nearby', which the scenario does not "
     "define (far, near)"),
    (("intentions.near = { duration_ms = 1000 }", "intentions.near = { duration_ms = [2, 1] }"),
     "s.toml:29: error: a duration must have 0 <= LOW <= HIGH <= 24 h, not [2, 1]"),
    (("intentions.near = { duration_ms = 1000 }", "intentions.near = { times = 0 }"),
     "s.toml:29: error: times must be a whole number >= 1, not 0"),
    (("intentions.near = { duration_ms = 1000 }", "speech = { utterance_ms = [3, 1] }"),
     "s.toml:29: error: an utterance's length must have 0 <= LOW <= HIGH <= 24 h, not [3, 1]"),
    (("intentions.near = { duration_ms = 1000 }", "speech = { words = 3 }"),
     "s.toml:29: error: unknown key 'words' in [speech] (keys: min_ms, ms_per_char, "
     "utterance_ms)"),
]


@pytest.mark.parametrize(("change", "message"), BAD_OPEN_LOOP,
                         ids=[m.split("error: ")[1][:40] for _, m in BAD_OPEN_LOOP])
def test_a_bad_open_loop_table_is_one_line_located_in_it(change: tuple[str, str],
                                                         message: str) -> None:
    old, new = change
    assert LAMP_OPEN_LOOP.count(old) == 1
    with pytest.raises(SortsketchError) as caught:
        parse_scenario(LAMP_OPEN_LOOP.replace(old, new).lstrip("\n"), lamp(), "s.toml")
    assert str(caught.value) == message


def test_utterance_ms_times_every_utterance_whatever_its_length() -> None:
    text = STEPS_SCENARIO.replace("version = 1", "version = 2") + "[speech]\nutterance_ms = 2000\n"
    r = steps_run(text, {"high": 7.0})
    said = np.flatnonzero(r.inputs["sayFinished"]).tolist()
    assert said[0] == 20  # 20 characters, but 2000 ms (not 1200) from the start
    program = compile_source(STEPS, "steps.sks")
    drawn = text.replace("utterance_ms = 2000", "utterance_ms = [500, 900]")
    for seed in range(5):
        r = run_closed_loop(program, SimulatedUser(parse_scenario(drawn, program),
                                                   np.random.default_rng(seed),
                                                   program=program), {"high": 7.0})
        assert 5 <= np.flatnonzero(r.inputs["sayFinished"])[0] <= 9
    with pytest.raises(SortsketchError, match="steps.toml:24: error: speech.utterance_ms "
                                              "needs version = 2"):
        parse_scenario(STEPS_SCENARIO + "[speech]\nutterance_ms = 2000\n", program, "steps.toml")


# version 3: people as the paper saw them ----------------------------------------------

LAMP_PEOPLE = LAMP_SCENARIO.replace("version = 1", "version = 3") + """
[feedback]
miss = { back = 0.25 }
go_along = 0.5
late = { probability = 0.2, ms = [1000, 3000] }
early = { probability = 0.3, ms = [0, 500] }

[person]
background_db = { distance = [0, 1] }
jitter = { distance = 0.1 }
"""


def test_version_3_reads_the_peoples_feedback_and_person_settings() -> None:
    scenario = parse_scenario(LAMP_PEOPLE, lamp(), "s.toml")
    assert scenario.miss == 0.0 and dict(scenario.miss_by) == {"back": 0.25}
    assert scenario.miss_of("back") == 0.25 and scenario.miss_of("next") == 0.0
    assert scenario.go_along == 0.5
    assert scenario.late == Sometimes(0.2, Duration(1000, 3000))
    assert scenario.early == Sometimes(0.3, Duration(0, 500))
    assert dict(scenario.background_db) == {"distance": (0.0, 1.0)}
    assert dict(scenario.jitter) == {"distance": 0.1}
    assert scenario.out_of_view is None
    plain = parse_scenario(LAMP_SCENARIO, lamp(), "s.toml")
    assert (plain.miss_by, plain.go_along, plain.late, plain.early) == ({}, 0.0, None, None)
    assert (plain.background_db, plain.jitter, plain.out_of_view) == ({}, {}, None)


def test_out_of_view_blanks_the_sketchs_camera_inputs_by_default() -> None:
    program = load("qa")
    text = bundled_scenario_text("qa").replace("version = 2", "version = 3") + (
        "\n[person]\nout_of_view = { per_min = 2, ms = [1000, 5000] }\n")
    away = parse_scenario(text, program, "qa.toml").out_of_view
    assert away == OutOfView(2.0, Duration(1000, 5000), ("faceYawAngle",))


# (old, new) in LAMP_PEOPLE -> the whole message
BAD_PEOPLE = [
    (("go_along = 0.5", "go_along = 2"),
     "s.toml:27: error: go_along must be a probability in [0, 1], not 2"),
    (("miss = { back = 0.25 }", "miss = { forward = 0.25 }"),
     "s.toml:26: error: miss must be a probability or a table of buttons { back = P, next = P }, "
     "not {'forward': 0.25}"),
    (("miss = { back = 0.25 }", "miss = { back = -1 }"),
     "s.toml:26: error: miss.back must be a probability in [0, 1], not -1"),
    (("late = { probability = 0.2, ms = [1000, 3000] }", "late = 0.2"),
     "s.toml:28: error: late must be a table { probability = P, ms = [LOW, HIGH] }, not 0.2"),
    (("early = { probability = 0.3, ms = [0, 500] }", "early = { probability = 0.3, ms = [500, 0] }"),
     "s.toml:29: error: early's ms must have 0 <= LOW <= HIGH <= 24 h, not [500, 0]"),
    (("background_db = { distance = [0, 1] }", "background_db = { voiceLevel = [0, 1] }"),
     "s.toml:32: error: background_db is for number inputs; 'voiceLevel' is not one of sketch "
     "lamp's (distance)"),
    (("background_db = { distance = [0, 1] }", "background_db = { distance = [1, 0] }"),
     "s.toml:32: error: a room level needs LOW <= HIGH, not [1, 0]"),
    (("jitter = { distance = 0.1 }", "jitter = { distance = -0.1 }"),
     "s.toml:33: error: a jitter is a standard deviation >= 0, not -0.1"),
    (("jitter = { distance = 0.1 }", "jitter = { pressed = 0.1 }"),
     "s.toml:33: error: jitter is for number inputs; 'pressed' is not one of sketch lamp's "
     "(distance)"),
    (("jitter = { distance = 0.1 }", "out_of_view = { per_min = 1, ms = 1000 }"),
     "s.toml:33: error: out_of_view: sketch lamp has no camera input "
     "(faceYawAngle, headTiltAngle, facePresent)"),
    (("jitter = { distance = 0.1 }", "out_of_view = { per_min = 1 }"),
     "s.toml:33: error: out_of_view must be a table { per_min = N, ms = [LOW, HIGH] } "
     "(and optionally inputs = [...]), not {'per_min': 1}"),
    (("jitter = { distance = 0.1 }", "away = true"),
     "s.toml:33: error: unknown key 'away' in [person] (keys: background_db, jitter, "
     "out_of_view)"),
]


@pytest.mark.parametrize(("change", "message"), BAD_PEOPLE,
                         ids=[m.split("error: ")[1][:40] for _, m in BAD_PEOPLE])
def test_a_bad_people_setting_is_one_located_line(change: tuple[str, str], message: str) -> None:
    old, new = change
    assert LAMP_PEOPLE.count(old) == 1
    with pytest.raises(SortsketchError) as caught:
        parse_scenario(LAMP_PEOPLE.replace(old, new).lstrip("\n"), lamp(), "s.toml")
    assert str(caught.value) == message


@pytest.mark.parametrize(("added", "message"), [
    ("[person]\njitter = {}", "s.toml:25: error: person needs version = 3"),
    ("[feedback]\ngo_along = 0.1", "s.toml:26: error: feedback.go_along needs version = 3"),
    ("[feedback]\nmiss = { back = 0.1 }", "s.toml:26: error: a per-button miss needs version = 3"),
])
def test_a_version_2_file_cannot_use_the_version_3_settings(added: str, message: str) -> None:
    text = LAMP_SCENARIO.replace("version = 1", "version = 2") + "\n" + added + "\n"
    with pytest.raises(SortsketchError) as caught:
        parse_scenario(text.lstrip("\n"), lamp(), "s.toml")
    assert str(caught.value) == message


def test_settings_from_code_are_checked_like_the_files() -> None:
    scenario = parse_scenario(LAMP_SCENARIO, lamp(), "s.toml")
    changed = with_settings(scenario, lamp(), {"feedback": {"go_along": 0.25},
                                               "person": {"jitter": {"distance": 1}}})
    assert changed.go_along == 0.25 and dict(changed.jitter) == {"distance": 1.0}
    assert changed.intentions == scenario.intentions
    with pytest.raises(SortsketchError) as caught:
        with_settings(scenario, lamp(), {"feedback": {"late": {"probability": 2, "ms": 1}}})
    assert str(caught.value) == ("feedback.late.probability: probability must be a "
                                 "probability in [0, 1], not 2")


def test_the_paper_sensor_model_drops_pauses_dropouts_rooms_and_leaving_the_view() -> None:
    program = load("qa")
    text = bundled_scenario_text("qa").replace("version = 2", "version = 3") + (
        "\n[person]\nout_of_view = { per_min = 2, ms = 1000 }\n"
        "background_db = { voiceLevel = [-78, -62] }\njitter = { faceYawAngle = 5 }\n")
    scenario = parse_scenario(text, program, "qa.toml")
    paper = with_sensor_model(scenario, "paper")
    assert with_sensor_model(scenario, "realistic") is scenario
    assert any(d.pauses for it in scenario.intentions.values() for d in it.inputs.values())
    for it in (*paper.intentions.values(), *paper.open_loop.intentions.values()):
        assert all(d.pauses is None and d.missing == 0 for d in it.inputs.values())
    assert (paper.out_of_view, paper.background_db, paper.jitter) == (None, {}, {})
    with pytest.raises(SortsketchError, match=r"^unknown sensor model 'exact' \(models: paper, "
                                              r"realistic\)$"):
        with_sensor_model(scenario, "exact")


def test_the_documented_people_settings_check_against_the_qa_sketch() -> None:
    doc = (Path(__file__).resolve().parent.parent / "docs" / "scenarios.md").read_text()
    section = doc.index("### People as the paper saw them")
    start = doc.index("```toml\n", section) + len("```toml\n")
    settings = doc[start : doc.index("```", start)]
    # the bundled Q&A scenario's own tables, with the documented ones instead of its [feedback]
    own = bundled_scenario_text("qa").replace("version = 2", "version = 3")
    own = own.replace("[feedback]\nreaction_ms = [700, 1500]\npatience_ms = [1500, 3000]\n", "")
    scenario = parse_scenario(own + "\n" + settings, load("qa"), "docs/scenarios.md")
    assert scenario.miss_of("back") == 0.3 and scenario.go_along == 0.5
    assert scenario.out_of_view is not None and scenario.out_of_view.inputs == ("faceYawAngle",)
    assert dict(scenario.jitter) == {"faceYawAngle": 5.0}
