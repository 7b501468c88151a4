"""Fuzzing the file readers: whatever the bytes, a result or one SortsketchError, quickly.

Inputs are random bytes, random JSON (deep, huge numbers, odd strings) and
real files of ``recordings/`` and ``tests/data/`` mutated by hypothesis
(hostile tokens spliced in, slices deleted or repeated, truncation). Every
reader a user can point at a file runs on them: recordings, traces (JSONL and
CSV), targets, corrections, holes files, posteriors, JS imports. Each case
must:

- return, or raise :class:`SortsketchError` (never another exception: no
  ``RecursionError``, ``OverflowError``, ``MemoryError``, ``KeyError``...);
  warnings other than our own are errors too;
- finish within :data:`CASE_SECONDS` of wall-clock time (a generous bound
  for a loaded two-core machine; an unbounded loop or a huge allocation
  fails it, and pytest-timeout ends a real hang);
- leave everything outside its own temporary folder untouched (the data
  folders' listings and mtimes are compared), and inside it create nothing
  but what the reader is meant to write (the import's output).
"""

from __future__ import annotations

import os
import tempfile
import time
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sortsketch.engine.vectorized import HoleGrid
from sortsketch.errors import SortsketchError
from sortsketch.interop.jsimport import import_js_file
from sortsketch.repair.corrections import load_corrections
from sortsketch.repair.posterior import Posterior, load_posterior, save_posterior
from sortsketch.traces.recording import TruncatedRecordingWarning, read_json_file, read_recording
from sortsketch.traces.sampling import NoInputsWarning, load_trace
from sortsketch.traces.targets import load_target

ROOT = Path(__file__).parent.parent
DATA = Path(__file__).parent / "data" / "traces"
WATCHED = (ROOT / "recordings", DATA, ROOT / "tests" / "data")
CASE_SECONDS = 30.0
INPUTS = {"faceAngle": "number", "voiceLevel": "number", "nextTapped": "event", "userPresent": "bool"}
FUZZ = settings(  # SORTSKETCH_FUZZ_EXAMPLES=5000 for a longer campaign
    max_examples=int(os.environ.get("SORTSKETCH_FUZZ_EXAMPLES", "60")),
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)

HOSTILE_TOKENS = [
    b"1e300", b"1e400", b"-1e400", b"NaN", b"Infinity", b"-Infinity", b"9" * 401, b"-" + b"1" * 120,
    b"[" * 100, b"{" * 70, b'{"a":' * 70, b"]" * 50, b'"', b"\\", b"\\u", b"\\ud800", b"\n", b"\r",
    b"\r\n", b"\x00", b"\xff\xfe", b"\xe2\x82", b",", b":", b"1734280000000", b"-1", b"true",
    b"null", b'""', b"{}", b"[]", b'"state"', b'"t"', b"0" * 30, b"1e-320", b"-0", b"4.9e-324",
]


def seed_files() -> dict[str, bytes]:
    """Real files to mutate, by name (their extension chooses the readers)."""
    paths = sorted((ROOT / "recordings").glob("*.jsonl")) + [
        DATA / "neck.jsonl",
        DATA / "neck.csv",
        DATA / "target.csv",
        DATA / "target.json",
        DATA / "corrections.json",
        DATA / "reference-js" / "sim.json",
    ]
    return {p.name: p.read_bytes() for p in paths}


SEEDS = seed_files()


@st.composite
def mutated(draw: st.DrawFn, data: bytes) -> bytes:
    """``data`` after a few random edits: splice a hostile token, delete, repeat, truncate."""
    out = bytearray(data)
    for _ in range(draw(st.integers(1, 4))):
        op = draw(st.sampled_from(["token", "delete", "repeat", "truncate", "byte"]))
        at = draw(st.integers(0, len(out)))
        if op == "token":
            out[at:at] = draw(st.sampled_from(HOSTILE_TOKENS))
        elif op == "delete":
            del out[at : at + draw(st.integers(1, 40))]
        elif op == "repeat":
            piece = bytes(out[at : at + draw(st.integers(1, 200))])
            out[at:at] = piece * draw(st.integers(1, 50))
        elif op == "truncate":
            del out[at:]
        elif at < len(out):
            out[at] = draw(st.integers(0, 255))
    return bytes(out)


json_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(10**30), 10**30)
    | st.floats(allow_nan=False, allow_infinity=False)
    | st.text(max_size=8)
    | st.sampled_from(["S1", "S2", "state", "t", "from_ms"]),
    lambda children: st.lists(children, max_size=5)
    | st.dictionaries(
        st.sampled_from(["t", "stream", "value", "from_ms", "to_ms", "state", "stamp", "traces",
                         "holes", "sortsketch", "version", "tick_ms", "x"]),
        children,
        max_size=5,
    ),
    max_leaves=30,
)


def json_text(value: Any) -> bytes:
    import json

    return json.dumps(value).encode("utf-8")


def snapshot() -> dict[str, tuple[int, int]]:
    """Every file under the watched data folders: its size and mtime."""
    out = {}
    for folder in WATCHED:
        for path in folder.rglob("*"):
            info = path.lstat()
            out[str(path)] = (info.st_size, info.st_mtime_ns)
    return out


@contextmanager
def guarded_case(tmp_path: Path) -> Iterator[Path]:
    """A fresh folder (also the working directory) for one case, and the case's checks."""
    folder = Path(tempfile.mkdtemp(dir=tmp_path))
    before = snapshot()
    cwd = os.getcwd()
    os.chdir(folder)
    start = time.perf_counter()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            warnings.simplefilter("ignore", TruncatedRecordingWarning)
            warnings.simplefilter("ignore", NoInputsWarning)
            yield folder
    finally:
        os.chdir(cwd)
    elapsed = time.perf_counter() - start
    assert elapsed < CASE_SECONDS, f"a case took {elapsed:.1f} s"
    assert snapshot() == before  # nothing outside the case's folder changed


def outcome(read: Callable[[], object]) -> str:
    """Run one reader: "ok" or "refused"; any other exception fails the test."""
    try:
        read()
    except SortsketchError as error:
        message = str(error)
        assert message and "\n" not in message, message  # one line, as the CLI prints it
        return "refused"
    return "ok"


def readers_for(name: str, path: Path, folder: Path) -> list[Callable[[], object]]:
    """Every reader a user could point at a file named like ``name``."""
    if name.endswith(".jsonl"):
        return [
            lambda: read_recording(path),
            lambda: load_trace(path, INPUTS, 100),
            lambda: load_target(path, 100),
        ]
    if name.endswith(".csv"):
        return [lambda: load_trace(path, INPUTS, 100), lambda: load_target(path, 100)]
    if name == "sim.json":
        return [lambda: import_js_file(path, folder / f"out-{time.perf_counter_ns()}.jsonl")]
    return [
        lambda: load_corrections(path),
        lambda: read_json_file(path, "holes file"),
        lambda: load_target(path, 100),
        lambda: import_js_file(path, folder / f"out-{time.perf_counter_ns()}.jsonl"),
    ]


def check_folder(folder: Path, name: str) -> None:
    """Only the input and import outputs (each a readable recording) may be in the folder."""
    for entry in folder.iterdir():
        if entry.name == name:
            continue
        assert entry.name.startswith("out-") and entry.suffix == ".jsonl", entry.name
        read_recording(entry)  # what the import wrote, the reader reads


@FUZZ
@given(data=st.data(), name=st.sampled_from(sorted(SEEDS)))
def test_mutated_real_files_are_read_or_refused_in_one_line(
    tmp_path: Path, data: st.DataObject, name: str
) -> None:
    content = data.draw(mutated(SEEDS[name]))
    with guarded_case(tmp_path) as folder:
        path = folder / name
        path.write_bytes(content)
        for read in readers_for(name, path, folder):
            outcome(read)
        check_folder(folder, name)


@FUZZ
@given(
    content=st.binary(max_size=2000),
    name=st.sampled_from(["r.jsonl", "t.csv", "g.json", "c.json", "sim.json", "p.npz"]),
)
def test_random_bytes_are_read_or_refused_in_one_line(
    tmp_path: Path, content: bytes, name: str
) -> None:
    with guarded_case(tmp_path) as folder:
        path = folder / name
        path.write_bytes(content)
        readers = [lambda: load_posterior(path)] if name == "p.npz" else readers_for(name, path, folder)
        for read in readers:
            outcome(read)
        check_folder(folder, name)


@FUZZ
@given(value=json_values, wrap=st.sampled_from(["plain", "array", "record", "traces", "deep"]))
def test_random_json_is_read_or_refused_in_one_line(tmp_path: Path, value: Any, wrap: str) -> None:
    header = b'{"sortsketch":"recording","version":1,"tick_ms":100}\n'
    if wrap == "array":
        value = [value]
    elif wrap == "record":
        value = {"t": value, "stream": "voiceLevel", "value": value}
    elif wrap == "traces":
        value = {"traces": {"state": [{"value": "S1", "stamp": 0}], "voiceLevel": [value]}}
    elif wrap == "deep":
        for _ in range(70):
            value = [value]
    text = json_text(value)
    with guarded_case(tmp_path) as folder:
        for name, content in (("c.json", text), ("sim.json", text), ("r.jsonl", header + text + b"\n")):
            path = folder / name
            path.write_bytes(content)
            for read in readers_for(name, path, folder):
                outcome(read)
            check_folder(folder, name)
            path.unlink()
            for entry in folder.iterdir():
                entry.unlink()


@FUZZ
@given(
    times=st.lists(
        st.floats(0, 1e13) | st.integers(0, 10**13) | st.sampled_from([86_400_000, 86_400_001, 0.1]),
        max_size=12,
    ),
    streams=st.lists(
        st.sampled_from(["state", "voiceLevel", "nextTapped", "userPresent", "x", "#end"]),
        min_size=12, max_size=12,
    ),
    values=st.lists(json_values, min_size=12, max_size=12),
    tick=st.sampled_from(["100", "0.001", "1e-300", "1e308", "33.3"]),
    ordered=st.booleans(),
)
def test_recordings_with_any_times_and_values_are_read_or_refused(
    tmp_path: Path, times: list[float], streams: list[str], values: list[Any], tick: str,
    ordered: bool,
) -> None:
    import json

    lines = [json.dumps({"sortsketch": "recording", "version": 1, "tick_ms": float(tick)})]
    for t, stream, value in zip(sorted(times) if ordered else times, streams, values, strict=False):
        lines.append(json.dumps({"t": t, "stream": stream, "value": value}))
    with guarded_case(tmp_path) as folder:
        path = folder / "r.jsonl"
        path.write_text("\n".join(lines) + "\n")
        for read in readers_for("r.jsonl", path, folder):
            outcome(read)
        if outcome(lambda: read_recording(path)) == "ok":  # and replay's tick count
            from sortsketch.traces.sampling import recording_ticks, tick_count

            recording = read_recording(path)
            outcome(lambda: tick_count(recording.last_t, float(tick)))
            outcome(lambda: recording_ticks(recording, float(tick)))


def valid_posterior_bytes() -> bytes:
    grid = HoleGrid(("above", "level"), ((False, True), (1.0, 2.0, 3.0)))
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "p.npz"
        save_posterior(path, Posterior("tiny", "0" * 64, grid, np.full(6, 1 / 6), [{"k": 1}]))
        return path.read_bytes()


POSTERIOR = valid_posterior_bytes()


@FUZZ
@given(data=st.data())
def test_mutated_posteriors_are_read_or_refused_in_one_line(
    tmp_path: Path, data: st.DataObject
) -> None:
    content = data.draw(mutated(POSTERIOR))
    with guarded_case(tmp_path) as folder:
        path = folder / "p.npz"
        path.write_bytes(content)
        if outcome(lambda: load_posterior(path)) == "ok":
            loaded = load_posterior(path)
            assert loaded.probs.shape == (loaded.grid.size,)
            assert abs(float(loaded.probs.sum()) - 1) < 1e-6


@FUZZ
@given(
    data=st.data(),
    dtype=st.sampled_from(["<f8", "<f4", "<f2", ">f8", "<i8", "<u2", "<c16", "|b1", "<m8"]),
    holes=st.lists(
        st.lists(st.integers(0, 3) | st.booleans() | st.text(max_size=2), max_size=3), max_size=3
    ),
)
def test_posteriors_of_any_dtype_and_grid_are_read_or_refused(
    tmp_path: Path, data: st.DataObject, dtype: str, holes: list[list[Any]]
) -> None:
    import io
    import json
    import zipfile

    size = int(np.prod([len(v) for v in holes]))
    count = data.draw(st.sampled_from([size, size, max(size - 1, 0), size + 1]))
    probs = data.draw(st.lists(st.floats() | st.integers(-5, 5), min_size=count, max_size=count))
    if data.draw(st.booleans()) and count:
        probs = [1 / count] * count  # a valid distribution, in whatever dtype was drawn
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # casting the drawn numbers to the drawn dtype
        values = np.array(probs, dtype=np.float64).astype(dtype)
    meta = {
        "format": "sortsketch-posterior", "version": 1, "program": "p", "sketch_hash": "h",
        "holes": [{"name": f"h{k}", "values": v} for k, v in enumerate(holes)], "history": [],
    }
    archive = io.BytesIO()
    with zipfile.ZipFile(archive, "w") as z:
        for key, array in (("probs", values),
                           ("meta", np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8))):
            member = io.BytesIO()
            np.save(member, array)
            z.writestr(f"{key}.npy", member.getvalue())
    with guarded_case(tmp_path) as folder:
        path = folder / "p.npz"
        path.write_bytes(archive.getvalue())
        if outcome(lambda: load_posterior(path)) == "ok":
            assert load_posterior(path).probs.dtype == np.float64


@pytest.mark.parametrize("name", sorted(SEEDS))
def test_the_unmutated_seeds_are_read(tmp_path: Path, name: str) -> None:
    with guarded_case(tmp_path) as folder:
        path = folder / name
        path.write_bytes(SEEDS[name])
        results = [outcome(read) for read in readers_for(name, path, folder)]
    assert "ok" in results  # its own reader accepts it: the fuzz starts from valid files
