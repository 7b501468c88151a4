"""``sortsketch.session.replay.compare``: a replay beside its recording, as a library call.

The ``replay`` command prints its verdict (``tests/test_record_replay.py``,
``tests/test_replay_exact.py``); these check the comparison itself on a recording the
simulated user makes, then on copies of it changed by hand.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import pytest

from sortsketch.errors import SortsketchError
from sortsketch.language import load
from sortsketch.session import interact
from sortsketch.session.replay import Comparison, compare, recorded_holes, replay
from sortsketch.traces import read_recording


@pytest.fixture
def recorded(tmp_path: Path) -> Path:
    """A neck session turn of the simulated user (seed 3), with its end record."""
    path = tmp_path / "neck.jsonl"
    interact(load("neck"), load("neck").initial_holes(), 3, path)
    return path


def compared(path: Path, label: str = "rec.jsonl") -> Comparison:
    program = load("neck")
    recording = read_recording(path)
    holes = recorded_holes(program, recording, label)
    return compare(program, recording, replay(program, recording, holes), label)


def rewritten(path: Path, out: Path, change: Callable[[dict], dict | None]) -> Path:
    """``path`` with each record line passed through ``change`` (None drops it)."""
    lines = path.read_text().splitlines()
    kept = [lines[0]]
    for line in lines[1:]:
        record = change(json.loads(line))
        if record is not None:
            kept.append(json.dumps(record))
    out.write_text("\n".join(kept) + "\n")
    return out


def test_a_recording_compared_with_its_own_replay_reproduces_in_full(recorded: Path) -> None:
    c = compared(recorded)
    assert c.reproduces and c.has_outputs and not c.cut
    assert c.overlap == 1.0
    assert c.first_differing_tick is None and c.output_difference is None
    assert c.recorded_states == c.replayed_states and len(c.replayed_states) == c.n_ticks


def test_a_state_changed_in_the_file_is_the_first_differing_tick(
    recorded: Path, tmp_path: Path
) -> None:
    program = load("neck")
    records = [json.loads(line) for line in recorded.read_text().splitlines()[1:]]
    changes = [r for r in records if r.get("stream") == "state" and r["t"] > 0]
    assert changes, "the turn changes state at least once"
    t_ms, was = changes[0]["t"], changes[0]["value"]
    other = next(s for s in program.states if s != was)

    def change(record: dict) -> dict:
        if record.get("stream") == "state" and record["t"] == t_ms:
            return {**record, "value": other}
        return record

    c = compared(rewritten(recorded, tmp_path / "changed.jsonl", change))
    tick = int(t_ms // program.tick_ms)
    assert not c.reproduces
    assert c.first_differing_tick == tick
    assert (c.recorded_states[tick], c.replayed_states[tick]) == (other, was)
    assert c.overlap < 1.0


def test_an_output_dropped_from_the_file_is_the_first_output_that_differs(
    recorded: Path, tmp_path: Path
) -> None:
    program = load("neck")
    records = [json.loads(line) for line in recorded.read_text().splitlines()[1:]]
    said = [r for r in records if r.get("stream") == "say" and r["t"] > 0]
    assert said, "the turn says something after init"
    dropped = said[0]
    c = compared(rewritten(recorded, tmp_path / "dropped.jsonl",
                           lambda r: None if r == dropped else r))
    assert not c.reproduces and c.first_differing_tick is None
    assert c.output_difference is not None
    _, recorded_output, replayed_output = c.output_difference
    assert replayed_output == (int(dropped["t"] // program.tick_ms), "say", dropped["value"])
    assert recorded_output != replayed_output


def test_a_recording_with_no_records_is_nothing_to_compare_named_as_the_user_gave_it(
    recorded: Path, tmp_path: Path
) -> None:
    empty = rewritten(recorded, tmp_path / "empty.jsonl", lambda r: None)
    with pytest.raises(SortsketchError) as caught:
        compared(empty, label="my/empty.jsonl")
    assert str(caught.value) == "my/empty.jsonl: a header and no records: nothing to replay"
