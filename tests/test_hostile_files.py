"""The hostile-file corpus: data files built to break readers, and the one line each gets.

Each ``tests/data/hostile/*.json`` file is one kind of input, ``{"description",
"cases": [...]}``; a case has a ``name``, a ``reader`` (below), a ``file``
name (created in the test's folder) and one way to make its content:

- ``lines``: a list of lines, each followed by a newline;
- ``text``: the content as it is;
- ``parts``: ``[[text, times], ...]``, each text repeated ``times`` times and
  all concatenated (for the megabyte lines and 2000-deep nestings);
- ``special``: ``"fifo"``, ``"directory"``, ``"symlink-to-dev-zero"``, or
  ``"sparse:SIZE"`` (a file of SIZE bytes that takes no disk); or ``device``:
  a device path (``/dev/null``) used instead of ``file``;
- ``npz``: a posterior archive built by :func:`build_npz` (below).

``encoding`` (default UTF-8) encodes ``lines``/``text``/``parts``: with
``latin-1``, ``\\u00ff`` stands for the byte 0xff. ``error`` is the whole message
of the :class:`SortsketchError` raised, with ``{path}`` for the file's path:
one line, as the CLI prints it. The readers:

- ``recording``: :func:`read_recording`;
- ``trace``: :func:`load_trace` for inputs ``voiceLevel`` (number) and
  ``nextTapped`` (event) at 100 ms per tick (CSV tables and recordings);
- ``ticks``: the same, then :func:`require_ticks` (what repair needs);
- ``target``: :func:`load_target` at 100 ms per tick;
- ``corrections``: :func:`load_corrections`;
- ``holes``: :func:`read_json_file` as a holes file;
- ``posterior``: :func:`load_posterior`;
- ``save-posterior``: :func:`save_posterior` of a small posterior *to* the path;
- ``import-js``: :func:`import_js_file` into ``out.jsonl`` (which must not remain).

Every case also checks that nothing but the case's own file is left in the
folder (no temporary, no partial output) and that a special file is still
what it was. Like the language corpus (``test_compliance.py``), the data says
what the readers do and this file only runs it.
"""

from __future__ import annotations

import io
import json
import os
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from sortsketch.engine.vectorized import HoleGrid
from sortsketch.errors import SortsketchError
from sortsketch.interop.jsimport import import_js_file
from sortsketch.repair.corrections import load_corrections
from sortsketch.repair.posterior import Posterior, load_posterior, save_posterior
from sortsketch.traces.recording import read_json_file, read_recording
from sortsketch.traces.sampling import load_trace, require_ticks
from sortsketch.traces.targets import load_target

CORPUS = Path(__file__).parent / "data" / "hostile"
INPUTS = {"voiceLevel": "number", "nextTapped": "event"}
TICK_MS = 100
GRID = HoleGrid(("above", "level"), ((False, True), (1.0, 2.0, 3.0)))


def corpus_cases() -> list[Any]:
    """Every case of every topic file, as pytest params with ``topic/name`` ids."""
    params = []
    for path in sorted(CORPUS.glob("*.json")):
        topic = json.loads(path.read_text(encoding="utf-8"))
        for case in topic["cases"]:
            params.append(pytest.param(case, id=f"{path.stem}/{case['name']}"))
    return params


def small_posterior() -> Posterior:
    """A valid posterior over a 2 x 3 grid (the tiny sketch's)."""
    return Posterior("tiny", "0" * 64, GRID, np.full(6, 1 / 6), [{"method": "bayes"}])


def build_npz(spec: dict[str, Any]) -> bytes:
    """A posterior archive from ``spec``.

    Keys: ``probs`` (values, default six times 1/6), ``dtype`` (numpy dtype
    string, default ``<f8``), ``shape`` (declared shape if not the values'),
    ``meta`` (keys merged into the valid metadata), ``meta_text`` (the raw
    metadata text instead), ``npy`` (true: a lone ``.npy`` of the values, no
    archive).
    """
    values = np.array(spec.get("probs", [1 / 6] * 6), dtype=spec.get("dtype", "<f8"))
    if spec.get("npy"):
        out = io.BytesIO()
        np.save(out, values)
        return out.getvalue()
    shape = tuple(spec.get("shape", values.shape))
    header = {"descr": np.lib.format.dtype_to_descr(values.dtype), "fortran_order": False,
              "shape": shape}
    if "descr" in spec:
        header["descr"] = spec["descr"]
    probs_member = io.BytesIO()
    np.lib.format.write_array_header_1_0(probs_member, header)
    probs_member.write(values.tobytes())
    meta = {
        "format": "sortsketch-posterior",
        "version": 1,
        "program": "tiny",
        "sketch_hash": "0" * 64,
        "holes": [{"name": n, "values": list(v)} for n, v in zip(GRID.names, GRID.values, strict=True)],
        "history": [],
        **spec.get("meta", {}),
    }
    meta_text = spec.get("meta_text", json.dumps(meta))
    meta_member = io.BytesIO()
    np.save(meta_member, np.frombuffer(meta_text.encode("utf-8"), dtype=np.uint8))
    archive = io.BytesIO()
    with zipfile.ZipFile(archive, "w") as z:
        z.writestr("probs.npy", probs_member.getvalue())
        z.writestr("meta.npy", meta_member.getvalue())
    return archive.getvalue()


def content_of(case: dict[str, Any]) -> bytes | None:
    """The case's file content, or None for a special file."""
    encoding = case.get("encoding", "utf-8")
    if "lines" in case:
        return "".join(line + "\n" for line in case["lines"]).encode(encoding)
    if "text" in case:
        return case["text"].encode(encoding)
    if "parts" in case:
        return "".join(text * times for text, times in case["parts"]).encode(encoding)
    if "npz" in case:
        return build_npz(case["npz"])
    return None


def make_file(case: dict[str, Any], folder: Path) -> Path:
    """Create the case's file in ``folder`` (or name its device); return its path."""
    if "device" in case:
        return Path(case["device"])
    path = folder / case["file"]
    content = content_of(case)
    special = case.get("special")
    if content is not None:
        path.write_bytes(content)
    elif special == "fifo":
        os.mkfifo(path)
    elif special == "directory":
        path.mkdir()
    elif special == "symlink-to-dev-zero":
        path.symlink_to("/dev/zero")
    elif special is not None and special.startswith("sparse:"):
        with path.open("wb") as handle:
            handle.truncate(int(special.split(":", 1)[1]))
    else:
        raise AssertionError(f"case {case['name']}: no content")
    return path


READERS: dict[str, Callable[[Path, Path], object]] = {
    "recording": lambda path, folder: read_recording(path),
    "trace": lambda path, folder: load_trace(path, INPUTS, TICK_MS),
    "ticks": lambda path, folder: require_ticks(load_trace(path, INPUTS, TICK_MS)),
    "target": lambda path, folder: load_target(path, TICK_MS),
    "corrections": lambda path, folder: load_corrections(path),
    "holes": lambda path, folder: read_json_file(path, "holes file"),
    "posterior": lambda path, folder: load_posterior(path),
    "save-posterior": lambda path, folder: save_posterior(path, small_posterior()),
    "import-js": lambda path, folder: import_js_file(path, folder / "out.jsonl"),
}


def kind_of(path: Path) -> str:
    """What is at ``path`` (without following a link), for the before/after check."""
    if path.is_symlink():
        return "symlink"
    if path.is_fifo():
        return "fifo"
    if path.is_char_device():
        return "device"
    if path.is_dir():
        return "directory"
    return "file" if path.exists() else "nothing"


@pytest.mark.parametrize("case", corpus_cases())
def test_hostile_file(case: dict[str, Any], tmp_path: Path) -> None:
    folder = tmp_path / "work"
    folder.mkdir()
    path = make_file(case, folder)
    kind = kind_of(path)
    before = path.read_bytes() if kind == "file" else None
    with pytest.raises(SortsketchError) as info:
        READERS[case["reader"]](path, folder)
    message = str(info.value)
    assert message == case["error"].replace("{path}", str(path))
    assert "\n" not in message
    assert kind_of(path) == kind  # a FIFO is still a FIFO, /dev/null still a device
    if before is not None:
        assert path.read_bytes() == before
    expected = [] if "device" in case else [case["file"]]
    assert sorted(os.listdir(folder)) == expected  # no temporary, no partial output


def cli_cases() -> list[Any]:
    """The corpus cases the CLI reads the same way: recordings given to ``trace``, JS imports."""
    return [
        param
        for param in corpus_cases()
        if "device" not in param.values[0]
        and (
            param.values[0]["reader"] == "import-js"
            or (param.values[0]["reader"] in ("recording", "trace")
                and param.values[0]["file"].endswith(".jsonl"))
        )
    ]


@pytest.mark.parametrize("case", cli_cases())
def test_the_cli_prints_the_one_line_and_exits_2(
    case: dict[str, Any], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from sortsketch.cli import main

    folder = tmp_path / "work"
    folder.mkdir()
    path = make_file(case, folder)
    if case["reader"] == "import-js":
        argv = ["import-js", str(path), "--out", str(folder / "out.jsonl")]
    else:
        argv = ["trace", "neck", str(path)]
    capsys.readouterr()
    assert main(argv) == 2
    message = case["error"].replace("{path}", str(path))
    if "error:" not in message:
        message = f"sortsketch: error: {message}"
    assert capsys.readouterr().err == message + "\n"
    assert sorted(os.listdir(folder)) == [case["file"]]


def test_nesting_at_the_limit_is_read_and_one_level_more_is_located() -> None:
    from sortsketch.limits import MAX_JSON_DEPTH, JsonLimitError, parse_json

    at_limit = "[" * MAX_JSON_DEPTH + "]" * MAX_JSON_DEPTH
    assert parse_json(at_limit) is not None
    with pytest.raises(JsonLimitError) as info:
        parse_json("[\n" * MAX_JSON_DEPTH + "[" + "]" * (MAX_JSON_DEPTH + 1))
    assert (info.value.msg, info.value.line) == (
        "nested deeper than 64 levels of arrays and objects", MAX_JSON_DEPTH + 1
    )


def test_brackets_inside_strings_and_escapes_do_not_count_as_nesting() -> None:
    from sortsketch.limits import parse_json

    text = json.dumps(["[" * 500, '\\"[[[', "\\\\", {"k[[[": "{{{" * 100}])
    assert parse_json(text)[0] == "[" * 500
    # the first string is one backslash: were its closing quote taken as escaped, the
    # brackets of the second string would look like 70 levels of nesting
    tricky = '["\\\\", "' + "[" * 70 + '"]'
    assert parse_json(tricky) == ["\\", "[" * 70]


def test_numbers_at_the_limits_are_read_and_beyond_them_refused() -> None:
    from sortsketch.limits import JsonLimitError, parse_json

    assert parse_json("[1.7976931348623157e308, -1.7976931348623157e308]") == [
        1.7976931348623157e308, -1.7976931348623157e308,  # the JS authors' +-MAX sentinels
    ]
    assert parse_json("-" + "9" * 100) == -int("9" * 100)
    for text, message in (
        ("9" * 101, "a 101-digit integer (numbers have at most 100 digits)"),
        ("1.8e308", "the number 1.8e308 is out of range"),
        ('{"s": "NaN",\n "x": NaN}', "NaN is not valid JSON"),
    ):
        with pytest.raises(JsonLimitError) as info:
            parse_json(text)
        assert info.value.msg == message
    with pytest.raises(JsonLimitError) as info:
        parse_json('{"s": "NaN",\n "x": NaN}')
    assert info.value.line == 2  # the NaN inside the string is not the culprit
