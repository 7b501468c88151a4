"""Tests of the behaviour folder (sortsketch.behaviour.folder), the driver contract
(sortsketch.behaviour.contract) and their commands: new, drivers, check --user."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from sortsketch.behaviour.contract import INPUTS, OUTPUTS, button_labels, driver_warnings
from sortsketch.behaviour.folder import create_behaviour, open_behaviour, resolve, write_holes
from sortsketch.cli import main
from sortsketch.errors import SortsketchError
from sortsketch.language import compile_source, load
from sortsketch.repair.pipeline import holes_from_posterior, load_prior
from sortsketch.session import interact, repair_loop

README_STORY = Path(__file__).resolve().parent.parent / "README.md"


def readme_sketch() -> str:
    """The README's example sketch, as a new user would copy it."""
    text = README_STORY.read_text()
    start = text.index("program storytelling;")
    return text[start : text.index("```", start)]


def test_the_contract_names_the_streams_the_drivers_make() -> None:
    from sortsketch.drivers.camera import STREAM_NAMES
    from sortsketch.drivers.touchscreen import tap_input
    from sortsketch.runtime.main import make_main

    filled = {i.name: i.driver for i in INPUTS}
    assert {n for n, d in filled.items() if d == "camera"} == set(STREAM_NAMES)
    assert filled["voiceLevel"] == "microphone" and filled["sayFinished"] == "speech"
    assert tap_input("Go back") == "goBackTapped" and tap_input("Next") == "nextTapped"
    sinks = make_main(load("neck"))  # the outputs main turns into driver sinks
    assert callable(sinks)
    assert {o.name: o.driver for o in OUTPUTS} == {
        "say": "speech", "show": "touchscreen", "buttons": "touchscreen", "gesture": "arm"}


def test_button_labels_are_found_in_init_and_transitions_literals_and_consts() -> None:
    assert button_labels(load("storytelling")) == {"Go back", "Next"}
    program = compile_source(
        'const b = "Yes,No"; states "a", "b"; input yesTapped: event; input noTapped: event;'
        ' output buttons: string; init { buttons(b); }'
        ' transition { if (yesTapped) { buttons("Done"); return "b"; } }', "x.sks")
    assert button_labels(program) == {"Yes", "No", "Done"}
    assert driver_warnings(program, "robot") == []


def test_check_warns_about_an_input_no_driver_fills_and_taps_no_button_makes(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    sketch = tmp_path / "story.sks"
    without_buttons = re.sub(r'output buttons.*\n|buttons\("Go back,Next"\); ', "", readme_sketch())
    sketch.write_text(without_buttons.replace("faceYawAngle", "faceYaw"))
    assert main(["check", str(sketch), "--user", "robot"]) == 0
    err = capsys.readouterr().err.splitlines()
    assert err == [
        f"sortsketch: warning: {sketch}: input faceYaw: no robot driver fills it "
        "(did you mean faceYawAngle?)",
        f"sortsketch: warning: {sketch}: feedback goBackTapped: no button can tap it: declare "
        "'output buttons: string;' and show one, e.g. buttons(\"Go back\") in init",
        f"sortsketch: warning: {sketch}: feedback nextTapped: no button can tap it: declare "
        "'output buttons: string;' and show one, e.g. buttons(\"Next\") in init",
    ]
    assert main(["check", str(sketch), "--user", "sim"]) == 0
    assert len(capsys.readouterr().err.splitlines()) == 2  # the scenario fills faceYaw
    assert main(["check", "neck", "--user", "robot"]) == 0
    assert capsys.readouterr().err == ""


def test_the_readme_example_as_written_gets_taps_that_fall_over_a_session(
    tmp_path: Path,
) -> None:
    program = compile_source(readme_sketch(), "story.sks")
    assert driver_warnings(program, "robot") == []
    its = list(repair_loop(program, 5, 0, tmp_path))
    taps = [it.taps for it in its]
    assert taps[0] > 0 and taps[-1] < taps[0], taps
    assert its[0].verdict == "repaired"


def test_the_drivers_command_prints_every_input_and_output(
    capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["drivers"]) == 0
    out = capsys.readouterr().out
    for name in ["faceYawAngle", "headTiltAngle", "facePresent", "voiceLevel", "sayFinished",
                 "goBackTapped", "say", "show", "buttons", "gesture"]:
        assert name in out, name


def test_new_writes_a_behaviour_folder_and_refuses_an_existing_one(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["new", "hello", "--dir", str(tmp_path)]) == 0
    folder = tmp_path / "hello"
    assert sorted(p.name for p in folder.iterdir()) == [
        "README.md", "hello.sks", "recordings", "scenario.toml"]
    assert main(["check", str(folder), "--user", "robot"]) == 0
    captured = capsys.readouterr()
    assert "ok: program hello" in captured.out and captured.err == ""
    assert main(["new", "hello", "--dir", str(tmp_path)]) == 2
    assert capsys.readouterr().err == f"sortsketch: error: {folder}: exists; not overwritten\n"
    assert main(["new", "../up", "--dir", str(tmp_path)]) == 2
    assert "a behaviour's name is a sketch name" in capsys.readouterr().err
    assert not (tmp_path.parent / "up").exists()


def test_a_folder_needs_exactly_one_sketch(tmp_path: Path) -> None:
    assert open_behaviour(tmp_path / "none") is None
    with pytest.raises(SortsketchError, match="holds one .sks sketch; found none"):
        open_behaviour(tmp_path)
    (tmp_path / "a.sks").write_text("")
    (tmp_path / "b.sks").write_text("")
    with pytest.raises(SortsketchError, match="found 2 \\(a.sks, b.sks\\)"):
        open_behaviour(tmp_path)


def test_a_session_in_a_folder_saves_posterior_and_holes_that_the_next_run_starts_from(
    tmp_path: Path,
) -> None:
    import functools

    behaviour = create_behaviour(tmp_path, "hello", "greeter")
    first = resolve(str(behaviour.folder))
    assert first.holes == first.program.initial_holes()
    assert first.record_dir == str(behaviour.recordings)
    assert first.posterior == str(behaviour.posterior) and first.scenario is not None
    its = list(repair_loop(first.program, 2, 0, first.record_dir, first.posterior,
                           functools.partial(interact, scenario=first.scenario),
                           holes_path=first.holes_path))
    assert len(list(behaviour.recordings.glob("*.jsonl"))) == 2
    saved = json.loads(behaviour.holes.read_text())["holes"]
    assert saved == its[-1].repaired
    posterior = load_prior(first.program, behaviour.posterior)
    assert holes_from_posterior(first.program, posterior) == its[-1].repaired
    again = resolve(str(behaviour.folder))
    assert again.holes == its[-1].repaired != first.holes
    behaviour.posterior.unlink()  # holes.json alone is read too
    write_holes(behaviour.holes, {**its[-1].repaired, "leaveWindow": 1000.0})
    assert resolve(str(behaviour.folder)).holes["leaveWindow"] == 1000.0
    explicit = resolve(str(behaviour.folder), holes=str(behaviour.holes), record=str(tmp_path))
    assert explicit.record_dir == str(tmp_path)


def test_a_folders_session_recordings_replay_exactly_by_their_path_alone(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``replay hello/recordings/X.jsonl`` finds the folder's sketch, and every interaction
    of a session (the first on the initial holes, the others on repaired ones) replays."""
    behaviour = create_behaviour(tmp_path, "hello", "greeter")
    assert main(["session", str(behaviour.folder), "--iterations", "3"]) == 0
    recordings = sorted(behaviour.recordings.glob("*.jsonl"))
    assert len(recordings) == 3
    capsys.readouterr()
    for recording in recordings:
        assert main(["replay", str(recording)]) == 0
        assert capsys.readouterr().out.splitlines()[-1] == "reproduces the recording exactly"


def test_every_command_that_takes_a_sketch_takes_a_behaviour_folder(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    behaviour = create_behaviour(tmp_path, "hello", "greeter")
    folder = str(behaviour.folder)
    assert main(["session", folder, "--iterations", "1"]) == 0
    (recording,) = (str(r) for r in behaviour.recordings.glob("*.jsonl"))
    capsys.readouterr()
    for args in (["trace", folder, recording], ["correct", folder, recording],
                 ["repair", folder, recording], ["apply", folder, "--holes", str(behaviour.holes)],
                 ["replay", recording, folder]):
        assert main(args) == 0, args
        out, err = capsys.readouterr()
        assert err == "" and out, args


def test_a_sketch_without_a_scenario_says_how_to_write_one(tmp_path: Path) -> None:
    sketch = tmp_path / "greet.sks"
    sketch.write_text((Path(__file__).resolve().parent.parent / "sortsketch" / "templates"
                       / "greeter.sks").read_text())
    with pytest.raises(SortsketchError, match="sketch greeter has no scenario for the "
                                              "simulated user: give --scenario FILE"):
        resolve(str(sketch))
    assert resolve(str(sketch), user="robot").scenario is None
    assert resolve("storytelling").scenario is not None  # a bundled task's own


def test_a_cut_down_copy_of_a_bundled_task_gets_its_scenario_for_its_own_inputs(
    tmp_path: Path,
) -> None:
    import numpy as np

    from sortsketch.drivers.simulated_user import make_simulated_user_driver
    from sortsketch.simulation import SimulatedUser, run_closed_loop

    sketch = tmp_path / "story.sks"
    sketch.write_text(readme_sketch())  # program storytelling, without speakingWindow
    resolved = resolve(str(sketch))
    program = resolved.program
    assert "speakingWindow" not in {h.name for h in program.holes}
    assert set(resolved.scenario.reference) == {h.name for h in program.holes}
    user = SimulatedUser(resolved.scenario, np.random.default_rng(0), program=program)
    assert list(user.sense(0)) == list(program.inputs)
    run = run_closed_loop(program, SimulatedUser(resolved.scenario, np.random.default_rng(0),
                                                 program=program))
    assert run.n_ticks > 0 and set(run.states) <= set(program.states)
    assert callable(make_simulated_user_driver("x", 0, program=program))
