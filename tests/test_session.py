"""The repair loop end to end with the simulated user, and the CLI commands."""

from pathlib import Path

import pytest

from sortsketch.cli import main
from sortsketch.language import load
from sortsketch.repair.posterior import load_posterior
from sortsketch.runtime.session import repair_loop


def test_storytelling_session_repairs_taps_fall_and_overlap_rises(tmp_path: Path) -> None:
    program = load("storytelling")
    its = list(repair_loop(program, 4, 0, tmp_path, tmp_path / "p.npz"))
    assert len(its) == 4
    assert its[-1].taps < its[0].taps
    assert its[-1].overlap_before > its[0].overlap_before
    assert its[0].overlap_after >= its[0].overlap_before
    assert load_posterior(tmp_path / "p.npz").map_holes() == its[-1].repaired
    assert len(list(tmp_path.glob("*.jsonl"))) == 4


def test_cli_session_and_replay(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["session", "neck", "--iterations", "2", "--record", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "repaired holes:" in out
    recording = sorted(tmp_path.glob("*.jsonl"))[0]
    assert main(["replay", str(recording)]) == 0
    assert "reproduces the recording exactly" in capsys.readouterr().out
    assert main(["replay", str(recording), "--set", "minTiltAngle=5"]) == 1
    assert "first differing tick" in capsys.readouterr().out


def test_unwritable_recording_folder_is_a_one_line_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert main(["session", "neck", "--record", str(blocker / "sub")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "recording folder" in err
