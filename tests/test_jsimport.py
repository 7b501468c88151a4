"""Tests of the importer for the reference JS recordings (sortsketch.interop.jsimport)."""

from __future__ import annotations

import cmath
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from sortsketch.errors import SortsketchError
from sortsketch.interop.jsimport import import_js, import_js_file, pose_features
from sortsketch.traces.recording import read_recording
from sortsketch.traces.sampling import load_trace

# Copies of /work/shared/reference-js (MIT, see the LICENSE.md next to them).
REFERENCE = Path(__file__).parent / "data" / "traces" / "reference-js"
RECORDED = REFERENCE / "recorded.json"
SIM = REFERENCE / "sim.json"
NECK_INPUTS = {
    "faceAngle": "number",
    "noseAngle": "number",
    "voiceLevel": "number",
    "readyTapped": "event",
    "nextTapped": "event",
    "goBackTapped": "event",
    "doneTapped": "event",
}


def stream(records: list[tuple[float, str, Any]], name: str) -> list[tuple[float, Any]]:
    return [(t, v) for t, s, v in records if s == name]


def independent_features(pose: dict[str, Any]) -> tuple[float, float]:
    """Tilt from the eye-to-eye vector; turn from the phase of nose relative to it (complex)."""
    at = {kp["part"]: complex(kp["position"]["x"], kp["position"]["y"]) for kp in pose["keypoints"]}
    eyes = at["leftEye"] - at["rightEye"]  # same direction as leftEye - midpoint
    nose = at["nose"] - (at["leftEye"] + at["rightEye"]) / 2
    tilt = math.degrees(cmath.phase(eyes))
    turn = abs(math.degrees(cmath.phase(nose / eyes))) - 90.0
    return tilt, turn


def test_recorded_session_imports_with_time_zero_at_the_first_state() -> None:
    header, records = import_js(RECORDED)
    assert [r[0] for r in records] == sorted(r[0] for r in records)
    assert records[0][0] == 0.0
    # S1 at stamp 3649.325 (the "I'm ready" tap); S2 at 5649.605 after the first "Next".
    assert [v for _, v in stream(records, "state")] == ["S1", "S2", "S3", "S4", "S5", "S6", "S7"]
    assert stream(records, "state")[1][0] == pytest.approx(5649.605 - 3649.325)
    assert stream(records, "readyTapped") == [(0.0, "I'm ready")]
    assert len(stream(records, "nextTapped")) == 6
    assert [v for _, v in stream(records, "doneTapped")] == ["Done"]
    assert stream(records, "goBackTapped") == []
    assert len(stream(records, "faceAngle")) == len(stream(records, "js.poses")) == 152
    assert len(stream(records, "voiceLevel")) == 151
    # The "Ready?" prompt at 1282 ms precedes the program: dropped, not clamped to 0.
    assert [v for _, v in stream(records, "js.setMessage")][0] == "Hello! Are you ready?"
    assert header == {
        "sortsketch": "recording",
        "version": 1,
        "program": "neck-reference",
        "tick_ms": 100,
        "holes": {"minLevel": -1.7976931348623157e308, "maxLevel": 1.7976931348623157e308},
        "started": "1970-01-01T00:00:00Z",
        "started_known": False,
        "source": "reference-js",
        "source_file": "recorded.json",
        "source_program": "makeNeckExercise",
        "source_start_stamp_ms": 3649.325,
    }


def test_face_and_nose_angles_match_a_hand_check_on_real_frames() -> None:
    raw = json.loads(RECORDED.read_text())["traces"]["poses"]
    _, records = import_js(RECORDED)
    face = stream(records, "faceAngle")
    nose = stream(records, "noseAngle")
    # Frame 0 by hand: leftEye (369.465, 207.930), rightEye (249.356, 190.934):
    # atan2(16.996, 120.109) = 8.054 degrees (tilted towards the person's right).
    assert face[0][1] == pytest.approx(8.054, abs=1e-3)
    for k in (0, 37, 75, 120, 151):
        tilt, turn = independent_features(raw[k]["value"][0])
        assert face[k] == (pytest.approx(raw[k]["stamp"] - 3649.325), pytest.approx(tilt, abs=1e-9))
        assert nose[k][1] == pytest.approx(turn, abs=1e-9)


def test_tilt_sign_follows_the_instructions_on_screen(tmp_path: Path) -> None:
    # "Tilt your head to LEFT" in S1, S3, S5 and to RIGHT in S2, S4, S6.
    trace = load_trace_of(RECORDED, tmp_path)
    assert trace.states is not None
    states = np.array(trace.states)
    face = trace.inputs["faceAngle"]
    for state, sign in (("S1", -1), ("S2", 1), ("S3", -1), ("S4", 1), ("S5", -1), ("S6", 1)):
        assert sign * np.nanmedian(face[states == state]) > 0, state


def load_trace_of(src: Path, folder: Path) -> Any:
    """Import ``src`` into ``folder`` and load it for the neck sketch's inputs."""
    dst = folder / (src.stem + ".jsonl")
    import_js_file(src, dst)
    return load_trace(dst, NECK_INPUTS, 100)  # type: ignore[arg-type]


def test_imported_recording_round_trips_through_the_reader(tmp_path: Path) -> None:
    for src in (RECORDED, SIM):
        header, records = import_js(src)
        dst = tmp_path / (src.stem + ".jsonl")
        summary = import_js_file(src, dst)
        recording = read_recording(dst)
        assert recording.header == header

        def plain(value: Any) -> Any:
            return None if isinstance(value, float) and math.isnan(value) else value

        assert recording.records == [(t, s, plain(v)) for t, s, v in records]
        assert summary.n_records == len(records)
        assert summary.duration_ms == records[-1][0]


def test_summary_counts_streams_and_dropped_records(tmp_path: Path) -> None:
    summary = import_js_file(RECORDED, tmp_path / "r.jsonl")
    assert summary.records_per_stream["faceAngle"] == 152
    assert summary.records_per_stream["nextTapped"] == 6
    assert summary.records_per_stream["state"] == 7
    # TabletFace, videoStart, tabletfaceLoaded, the "Ready?" message and its button
    assert summary.dropped_before_start == 5
    assert summary.duration_ms == pytest.approx(18884.501 - 3649.325)
    assert summary.start_stamp_ms == 3649.325


def test_imported_session_loads_as_a_trace_of_about_150_ticks(tmp_path: Path) -> None:
    trace = load_trace_of(RECORDED, tmp_path)
    # last record (a voice level) 15235 ms after the start -> tick 152
    assert trace.n_ticks == 153
    assert np.isfinite(trace.inputs["faceAngle"]).all()
    assert trace.inputs["readyTapped"].nonzero()[0].tolist() == [0]
    assert trace.inputs["nextTapped"].nonzero()[0].tolist() == [20, 41, 58, 76, 93, 107]
    assert trace.inputs["doneTapped"].nonzero()[0].tolist() == [125]
    assert trace.states is not None
    assert trace.states[0] == "S1" and trace.states[20] == "S2" and trace.states[-1] == "S7"
    assert np.isnan(trace.inputs["voiceLevel"][:2]).all()  # voice starts 200 ms after the tap
    assert not np.isnan(trace.inputs["voiceLevel"][2:]).any()


def test_simulator_output_imports_its_angles_and_raw_streams(tmp_path: Path) -> None:
    header, records = import_js(SIM)
    assert header["holes"] == {} and header["source_start_stamp_ms"] == 0.0
    first_face = json.loads(SIM.read_text())["traces"]["faceAngle"][0]["value"]
    assert stream(records, "faceAngle")[0] == (0.0, first_face)
    assert len(stream(records, "noseAngle")) == 448
    assert stream(records, "js.intention")[0] == (0.0, {"value": "intention_center", "flag": False})
    assert stream(records, "js.action")[0] == (0.0, "facing_center")
    trace = load_trace_of(SIM, tmp_path)
    assert trace.n_ticks == 448
    assert trace.states is not None and trace.states[-1] == "S7"


def write_js(tmp_path: Path, data: Any) -> Path:
    path = tmp_path / "js.json"
    path.write_text(json.dumps(data))
    return path


def kp(part: str, x: float, y: float) -> dict[str, Any]:
    return {"part": part, "score": 0.9, "position": {"x": x, "y": y}}


def test_taps_poses_and_missing_keypoints_in_a_small_file(tmp_path: Path) -> None:
    level_eyes = [kp("leftEye", 120, 100), kp("rightEye", 80, 100)]
    data = {
        "traces": {
            "state": [{"value": "S1", "stamp": 1000}],
            "askMultipleChoiceFinished": [
                {"value": "Go back", "stamp": 1100},
                {"value": "Maybe", "stamp": 1200},
            ],
            "poses": [
                {"value": [], "stamp": 1000},
                {"value": [{"score": 0.5, "keypoints": level_eyes}], "stamp": 1100},
                {
                    "value": [
                        {"score": 0.2, "keypoints": [*level_eyes, kp("nose", 100, 100)]},
                        {"score": 0.8, "keypoints": [*level_eyes, kp("nose", 110, 120)]},
                    ],
                    "stamp": 1200,
                },
            ],
        },
        "settings": {"progParams": {"inactiveTimeout": 3000, "speech": "x"}},
    }
    header, records = import_js(write_js(tmp_path, data))
    assert header["holes"] == {"inactiveTimeout": 3000}
    assert stream(records, "goBackTapped") == [(100.0, "Go back")]
    assert [v for _, v in stream(records, "js.askMultipleChoiceFinished")] == ["Go back", "Maybe"]
    face = [v for _, v in stream(records, "faceAngle")]
    nose = [v for _, v in stream(records, "noseAngle")]
    assert math.isnan(face[0]) and math.isnan(nose[0])  # no pose
    assert math.isnan(face[1]) and math.isnan(nose[1])  # no nose
    # best pose (0.8): eyes level -> tilt 0; nose (10, 20) from the midpoint:
    # acos(10 / sqrt(500)) - 90 = 63.435 - 90 = -26.565 degrees
    assert face[2] == 0.0
    assert nose[2] == pytest.approx(-26.565, abs=1e-3)


def test_pose_features_of_a_nose_on_the_eye_midpoint_has_no_nose_angle() -> None:
    face, nose = pose_features(
        [{"score": 1, "keypoints": [kp("leftEye", 2, 0), kp("rightEye", 0, 0), kp("nose", 1, 0)]}]
    )
    assert face == 0.0 and math.isnan(nose)


@pytest.mark.parametrize(
    ("content", "reason"),
    [
        ("[1, 2]", "the top level is not a JSON object"),
        ('{"trace": {}}', 'no "traces" object'),
        ("{not json", "invalid JSON at line 1: Expecting property name enclosed in double quotes"),
        ('{"traces": {"poses": {}}}', "traces.poses is not a list"),
        ('{"traces": {"state": [{"value": "S1"}]}}', "traces.state[0].stamp is not a number"),
        ('{"traces": {"state": [7]}}', "traces.state[0] is not a {value, stamp} object"),
        (
            '{"traces": {"state": [{"value": 1, "stamp": 0}]}}',
            "traces.state[0]: a state must be a non-empty string",
        ),
        (
            '{"traces": {"voiceLevel": [{"value": "loud", "stamp": 0}]}}',
            "traces.voiceLevel[0]: voiceLevel must be a number",
        ),
        (
            '{"traces": {"poses": [{"value": [{"keypoints": 3}], "stamp": 0}]}}',
            "traces.poses[0] is not a list of PoseNet poses",
        ),
        ('{"traces": {}, "settings": []}', '"settings" is not an object'),
        (
            '{"traces": {"voiceLevel": [{"value": Infinity, "stamp": 0}]}}',
            "invalid JSON at line 1: Infinity is not valid JSON",
        ),
    ],
)
def test_foreign_json_is_rejected_with_a_reason(tmp_path: Path, content: str, reason: str) -> None:
    path = tmp_path / "foreign.json"
    path.write_text(content)
    with pytest.raises(SortsketchError) as info:
        import_js(path)
    assert str(info.value) == (
        f"{path}: not a recording of the reference JS implementation: {reason}"
    )


def test_import_refuses_to_overwrite_and_reports_missing_files(tmp_path: Path) -> None:
    dst = tmp_path / "out.jsonl"
    dst.write_text("keep\n")
    with pytest.raises(SortsketchError, match="refusing to overwrite"):
        import_js_file(RECORDED, dst)
    assert dst.read_text() == "keep\n"
    with pytest.raises(SortsketchError) as info:
        import_js(tmp_path / "nope.json")
    assert str(info.value) == f"{tmp_path / 'nope.json'}: no such file"


def test_the_authors_max_sentinels_in_the_header_are_kept_as_they_are(tmp_path: Path) -> None:
    dst = tmp_path / "recorded.jsonl"
    import_js_file(RECORDED, dst)
    holes = read_recording(dst).header["holes"]
    assert holes == {"minLevel": -1.7976931348623157e308, "maxLevel": 1.7976931348623157e308}


def test_epoch_stamps_are_fine_when_the_start_is_an_epoch_stamp_too(tmp_path: Path) -> None:
    src = tmp_path / "epoch.json"
    base = 1734280000000
    src.write_text(json.dumps({"traces": {
        "state": [{"value": "S1", "stamp": base}],
        "voiceLevel": [{"value": -80, "stamp": base + 150}, {"value": -70, "stamp": base - 5}],
    }}))
    summary = import_js_file(src, tmp_path / "out.jsonl")
    assert (summary.duration_ms, summary.dropped_before_start) == (150.0, 1)
    assert [r.t for r in read_recording(tmp_path / "out.jsonl").records] == [0.0, 150.0]
