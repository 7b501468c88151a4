"""Import recordings saved by the paper authors' JavaScript (Cycle.js) implementation.

Their files are one JSON object::

    {"traces": {STREAM: [{"value": V, "stamp": MS}, ...], ...},
     "settings": {"progName": "makeNeckExercise", "progParams": {...}}}

with stamps in ms since the web page loaded. ``recorded.json`` (a real
session) has PoseNet ``poses``, ``voiceLevel``, the tapped button labels
(``askMultipleChoiceFinished``), UI streams and the program's ``state``;
the simulator's ``sim.json`` has ``faceAngle``, ``noseAngle``, ``intention``
(with a ``flag`` per record), ``action``, the taps and ``state``, and repeats
``traces`` under ``input`` (the same content; we read ``traces`` only).

What the import produces, in our JSONL recording format:

- ``faceAngle``, ``noseAngle`` (numbers, degrees): copied when the file has
  them, otherwise computed from the best pose of each ``poses`` record
  (:func:`pose_features`); NaN (null) when no pose, nose or eye is seen;
- ``readyTapped``, ``nextTapped``, ``goBackTapped``, ``doneTapped`` (events,
  whose value is the button label) from ``askMultipleChoiceFinished``;
- ``state`` and ``voiceLevel`` under their own names;
- every other source stream, unchanged, as ``js.<name>`` (``js.poses``,
  ``js.askMultipleChoiceFinished``, ...). A record carrying keys besides
  ``value`` and ``stamp`` (``sim.json``'s ``flag``) is kept whole, minus the
  stamp, so nothing is lost.

Time 0 is the stamp of the first ``state`` record. In ``recorded.json`` that
is the very stamp of the "I'm ready" tap, of ``startRecording`` and of the
first pose (3649.325 ms): the program's FSM starts in S1 there, and the
stream data a sketch reads begins there; in ``sim.json`` it is 0. Without a
``state`` stream, the "I'm ready" tap is used, else the earliest stamp.
Records stamped before time 0 (page loading, the "Ready?" prompt) precede the
program and are dropped (counted in :class:`ImportSummary`), since our
format has no negative times and clamping them would invent simultaneity.

The JS files carry no wall-clock time, so the header's ``started`` is the
placeholder ``1970-01-01T00:00:00Z`` and ``"started_known": false`` says so.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sortsketch.errors import SortsketchError
from sortsketch.limits import MAX_DURATION_MS, JsonError, parse_json, read_input_bytes
from sortsketch.traces.recording import RecordingWriter

PROGRAM = "neck-reference"
TICK_MS = 100
RAW_PREFIX = "js."
UNKNOWN_START = "1970-01-01T00:00:00Z"

TAP_STREAMS: dict[str, str] = {
    "I'm ready": "readyTapped",
    "Next": "nextTapped",
    "Go back": "goBackTapped",
    "Done": "doneTapped",
}
"""Button label -> event stream produced for it."""

HOLE_PARAMS = (
    "minLevel",
    "maxLevel",
    "inactiveTimeout",
    "activeTimeout",
    "useFaceAngle",
    "flipSign",
)
"""``settings.progParams`` keys of ``makeNeckExercise`` that are holes of the neck sketch."""

_RENAMED = ("state", "voiceLevel", "faceAngle", "noseAngle")

JsRecord = tuple[float, str, object]


@dataclass(frozen=True)
class ImportSummary:
    """What an import wrote: record counts per stream, duration, dropped records."""

    records_per_stream: dict[str, int]
    duration_ms: float
    dropped_before_start: int
    start_stamp_ms: float

    @property
    def n_records(self) -> int:
        """Records written, header excluded."""
        return sum(self.records_per_stream.values())


def _fail(src: Path, reason: str) -> SortsketchError:
    return SortsketchError(f"{src}: not a recording of the reference JS implementation: {reason}")


def _is_number(x: Any) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool)


def _point(keypoints: Mapping[str, Any], part: str) -> tuple[float, float] | None:
    kp = keypoints.get(part)
    if kp is None:
        return None
    return float(kp["position"]["x"]), float(kp["position"]["y"])


def pose_features(poses: list[Any]) -> tuple[float, float]:
    """``(faceAngle, noseAngle)`` in degrees from one PoseNet result (a list of poses).

    Uses the highest-scoring pose (PoseNet lists it first). With ``m`` the
    midpoint of the eyes, ``v = leftEye - m`` and ``n = nose - m`` (image
    pixels, y down): ``faceAngle = atan2(v.y, v.x)`` (head tilt) and
    ``noseAngle = acos(v.n / (|v| |n|)) - 90`` (nose off the eye line's
    normal, i.e. head turn). Both are NaN without a pose, nose or eye, and the
    nose angle is NaN when a vector is zero.
    """
    if not poses:
        return math.nan, math.nan
    best = max(poses, key=lambda pose: pose.get("score", 0.0))
    keypoints = {kp["part"]: kp for kp in best["keypoints"]}
    nose, left, right = (_point(keypoints, p) for p in ("nose", "leftEye", "rightEye"))
    if nose is None or left is None or right is None:
        return math.nan, math.nan
    mx, my = (left[0] + right[0]) / 2, (left[1] + right[1]) / 2
    vx, vy = left[0] - mx, left[1] - my
    nx, ny = nose[0] - mx, nose[1] - my
    face = math.degrees(math.atan2(vy, vx))
    norms = math.hypot(vx, vy) * math.hypot(nx, ny)
    if norms == 0:
        return face, math.nan
    cosine = max(-1.0, min(1.0, (vx * nx + vy * ny) / norms))
    return face, math.degrees(math.acos(cosine) - math.pi / 2)


def _read_source(src: Path) -> tuple[dict[str, list[dict[str, Any]]], dict[str, Any]]:
    """Load and shape-check the JS file (within :mod:`sortsketch.limits`); traces, settings."""
    raw = read_input_bytes(src, "JSON file")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise _fail(src, "not UTF-8 text") from None
    try:
        data = parse_json(text)
    except JsonError as error:
        at = f" at line {error.line}" if error.line is not None else ""
        raise _fail(src, f"invalid JSON{at}: {error.msg}") from None
    if not isinstance(data, dict):
        raise _fail(src, "the top level is not a JSON object")
    traces = data.get("traces")
    if not isinstance(traces, dict):
        raise _fail(src, 'no "traces" object')
    settings = data.get("settings", {})
    if not isinstance(settings, dict):
        raise _fail(src, '"settings" is not an object')
    for name, records in traces.items():
        if not isinstance(records, list):
            raise _fail(src, f"traces.{name} is not a list")
        for k, record in enumerate(records):
            if not isinstance(record, dict) or "value" not in record:
                raise _fail(src, f"traces.{name}[{k}] is not a {{value, stamp}} object")
            stamp: Any = record.get("stamp")
            if not _is_number(stamp) or not math.isfinite(stamp):
                raise _fail(src, f"traces.{name}[{k}].stamp is not a number")
    return traces, settings


def _check_stamps(src: Path, traces: Mapping[str, list[dict[str, Any]]], start: float) -> None:
    """Every stamp at most 24 h after time 0 (earlier ones are dropped, not checked)."""
    for name, records in traces.items():
        for k, record in enumerate(records):
            stamp = float(record["stamp"])
            if stamp - start > MAX_DURATION_MS:
                raise _fail(
                    src,
                    f"traces.{name}[{k}].stamp is {_ms(record['stamp'])} ms, more than 24 h "
                    f"after the start ({start:g} ms)",
                )


def _ms(stamp: float) -> str:
    """A stamp for a message: integers as written, other numbers in ``%g``."""
    return str(stamp) if isinstance(stamp, int) and abs(stamp) < 10**16 else f"{float(stamp):g}"


def _start_stamp(traces: Mapping[str, list[dict[str, Any]]]) -> float:
    """Time 0: the first state record, else the "I'm ready" tap, else the earliest stamp."""
    if traces.get("state"):
        return float(min(r["stamp"] for r in traces["state"]))
    ready = [
        r["stamp"] for r in traces.get("askMultipleChoiceFinished", []) if r["value"] == "I'm ready"
    ]
    if ready:
        return float(min(ready))
    stamps = [r["stamp"] for records in traces.values() for r in records]
    return float(min(stamps)) if stamps else 0.0


def _derived(src: Path, name: str, k: int, record: Mapping[str, Any]) -> list[tuple[str, object]]:
    """The streams one source record turns into (besides its raw copy)."""
    value = record["value"]
    where = f"traces.{name}[{k}]"
    if name == "state":
        if not isinstance(value, str) or not value:
            raise _fail(src, f"{where}: a state must be a non-empty string")
        return [("state", value)]
    if name in ("voiceLevel", "faceAngle", "noseAngle"):
        if value is not None and not _is_number(value):
            raise _fail(src, f"{where}: {name} must be a number")
        return [(name, math.nan if value is None else float(value))]
    if name == "askMultipleChoiceFinished":
        stream = TAP_STREAMS.get(value) if isinstance(value, str) else None
        return [(stream, value)] if stream else []
    return []


def _pose_records(src: Path, k: int, value: Any, has_angles: bool) -> list[tuple[str, object]]:
    if has_angles:
        return []
    try:
        face, nose = pose_features(value)
    except (TypeError, KeyError, AttributeError, ValueError):
        raise _fail(src, f"traces.poses[{k}] is not a list of PoseNet poses") from None
    return [("faceAngle", face), ("noseAngle", nose)]


def import_js(src: Path) -> tuple[dict[str, Any], list[JsRecord]]:
    """Convert a reference JS recording into our header and records.

    Returns:
        ``(header, records)``: the recording header, and ``(t_ms, stream,
        value)`` records sorted by time (stable: streams keep source order
        within a stamp), with time 0 at the program's start (module docs).

    Raises:
        SortsketchError: not a file of the JS implementation, with the reason.
    """
    header, records, _ = _convert(Path(src))
    return header, records


def _convert(src: Path) -> tuple[dict[str, Any], list[JsRecord], int]:
    """:func:`import_js`, also counting the records dropped before time 0."""
    traces, settings = _read_source(src)
    start = _start_stamp(traces)
    _check_stamps(src, traces, start)
    dropped = 0
    has_angles = "faceAngle" in traces or "noseAngle" in traces
    records: list[JsRecord] = []
    for name, source_records in traces.items():
        for k, record in enumerate(source_records):
            t = float(record["stamp"]) - start
            if t < 0:
                dropped += 1
                continue
            produced = _derived(src, name, k, record)
            if name == "poses":
                produced += _pose_records(src, k, record["value"], has_angles)
            if name not in _RENAMED:
                extra = {key: v for key, v in record.items() if key != "stamp"}
                raw = extra if set(extra) != {"value"} else record["value"]
                produced.append((RAW_PREFIX + name, raw))
            records.extend((t, stream, value) for stream, value in produced)
    records.sort(key=lambda r: r[0])
    params = settings.get("progParams", {})
    holes = {k: params[k] for k in HOLE_PARAMS if isinstance(params, dict) and k in params}
    header: dict[str, Any] = {
        "sortsketch": "recording",
        "version": 1,
        "program": PROGRAM,
        "tick_ms": TICK_MS,
        "holes": holes,
        "started": UNKNOWN_START,
        "started_known": False,
        "source": "reference-js",
        "source_file": src.name,
        "source_program": settings.get("progName"),
        "source_start_stamp_ms": start,
    }
    return header, records, dropped


def import_js_file(src: Path, dst: Path) -> ImportSummary:
    """Import ``src`` (a JS recording) into a new JSONL recording ``dst``.

    ``dst`` is created exclusively; if the import fails after that (a record
    too long for a recording line, Ctrl-C), the partial ``dst`` is removed.
    The header's hole values are copied as they are, the authors' ``±MAX``
    sentinels (``±1.7976931348623157e308``, "no limit") included.

    Raises:
        SortsketchError: ``src`` is not a JS recording (or holds what a
            recording cannot: a record line over the limit), or ``dst`` exists.
    """
    header, records, dropped = _convert(Path(src))
    writer = RecordingWriter(dst, header)
    try:
        writer.open()
    except ValueError as error:
        raise _fail(src, f"the header cannot be recorded: {error}") from None
    try:
        for t, stream, value in records:
            try:
                writer.write(t, stream, value)
            except ValueError as error:
                raise _fail(src, f"{stream} at {t:g} ms cannot be recorded: {error}") from None
    except BaseException:
        writer.close()
        Path(dst).unlink(missing_ok=True)
        raise
    writer.close()
    return ImportSummary(
        records_per_stream=dict(Counter(stream for _, stream, _ in records)),
        duration_ms=records[-1][0] if records else 0.0,
        dropped_before_start=dropped,
        start_stamp_ms=float(header["source_start_stamp_ms"]),
    )
