"""Posterior files: round trip, atomic replacement, and clear errors for bad files."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from tiny_sketch import TINY

from sortsketch.engine.vectorized import HoleGrid
from sortsketch.errors import SortsketchError
from sortsketch.language import compile_source, load
from sortsketch.repair import joint_prior
from sortsketch.repair.posterior import (
    Posterior,
    load_posterior,
    save_posterior,
    update_posterior,
)


def tiny_posterior() -> Posterior:
    program = compile_source(TINY, "tiny.sks")
    probs = np.array([0.1, 0.2, 0.3, 0.05, 0.15, 0.2])
    post = Posterior.prior_of(program, probs)
    post.history = [{"inputs": ["a.csv"], "method": "bayes"}]
    return post


def test_a_saved_posterior_loads_back_equal(tmp_path: Path) -> None:
    path = tmp_path / "p.npz"
    post = tiny_posterior()
    save_posterior(path, post)
    loaded = load_posterior(path)
    np.testing.assert_array_equal(loaded.probs, post.probs)
    assert loaded.grid == post.grid
    assert (loaded.program, loaded.sketch_hash, loaded.history) == (
        post.program, post.sketch_hash, post.history
    )
    assert loaded.map_holes() == {"above": False, "level": 3.0}
    np.testing.assert_allclose(loaded.marginal("above"), [0.6, 0.4])


def test_a_failure_during_the_write_leaves_the_old_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "p.npz"
    save_posterior(path, tiny_posterior())
    before = path.read_bytes()
    newer = tiny_posterior()
    newer.probs = np.full(6, 1 / 6)

    def broken_fsync(fd: int) -> None:
        raise OSError(5, "Input/output error")

    monkeypatch.setattr(os, "fsync", broken_fsync)
    with pytest.raises(SortsketchError) as info:
        save_posterior(path, newer)
    monkeypatch.undo()
    assert str(info.value) == f"{path}: cannot write: Input/output error"
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["p.npz"]  # no temporary left


def test_a_missing_file_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(SortsketchError, match="no such posterior file"):
        load_posterior(tmp_path / "none.npz")


def test_a_corrupt_file_is_a_clear_error(tmp_path: Path) -> None:
    path = tmp_path / "p.npz"
    path.write_bytes(b"this is not a zip archive at all" * 10)
    with pytest.raises(SortsketchError, match="not a readable posterior file"):
        load_posterior(path)


@pytest.mark.parametrize("keep", [0.1, 0.5, 0.9, 0.99])
def test_a_truncated_file_is_a_clear_error(tmp_path: Path, keep: float) -> None:
    path = tmp_path / "p.npz"
    save_posterior(path, tiny_posterior())
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])
    with pytest.raises(SortsketchError, match="corrupt or truncated"):
        load_posterior(path)


def test_a_flipped_byte_in_the_probabilities_is_caught(tmp_path: Path) -> None:
    path = tmp_path / "p.npz"
    save_posterior(path, tiny_posterior())
    data = bytearray(path.read_bytes())
    at = data.find(np.array([0.1, 0.2]).tobytes())
    assert at > 0
    data[at + 3] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(SortsketchError, match="corrupt or truncated"):
        load_posterior(path)


def test_a_posterior_of_another_sketch_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "p.npz"
    save_posterior(path, tiny_posterior())
    qa = load("qa")
    with pytest.raises(SortsketchError, match="made for another version of the sketch"):
        load_posterior(path).check_for(qa, str(path))


def test_a_posterior_of_another_grid_is_refused(tmp_path: Path) -> None:
    program = compile_source(TINY, "tiny.sks")
    other = HoleGrid(("above", "level"), ((False, True), (1.0, 2.0, 4.0)))
    path = tmp_path / "p.npz"
    save_posterior(path, Posterior(program.name, program.content_hash, other, joint_prior(program)))
    with pytest.raises(SortsketchError, match="hole grid differs"):
        load_posterior(path).check_for(program, str(path))


def test_probabilities_that_do_not_sum_to_one_are_refused(tmp_path: Path) -> None:
    post = tiny_posterior()
    post.probs = post.probs * 2
    path = tmp_path / "p.npz"
    save_posterior(path, post)
    with pytest.raises(SortsketchError, match="sum to 2"):
        load_posterior(path)


def test_atomic_writes_are_not_private_and_keep_an_existing_files_mode(tmp_path):
    import os

    from sortsketch.atomic import write_text_atomic

    path = tmp_path / "holes.json"
    write_text_atomic(path, "{}")
    assert os.stat(path).st_mode & 0o777 == 0o644
    os.chmod(path, 0o640)
    write_text_atomic(path, "{}\n")
    assert os.stat(path).st_mode & 0o777 == 0o640
    assert path.read_text() == "{}\n"


UPDATER = """
import sys

import numpy as np

from sortsketch.engine.vectorized import HoleGrid
from sortsketch.repair.posterior import Posterior, update_posterior

path, who, count = sys.argv[1], sys.argv[2], int(sys.argv[3])
grid = HoleGrid(("a",), ((1.0, 2.0),))


def append(k):
    def update(current):
        history = [] if current is None else current.history
        return Posterior("p", "h", grid, np.array([0.5, 0.5]), [*history, {"by": who, "k": k}])

    return update


for k in range(count):
    update_posterior(path, append(k))
"""


def test_two_processes_updating_one_posterior_lose_no_update(tmp_path: Path) -> None:
    path = tmp_path / "p.npz"
    count = 25
    procs = [
        subprocess.Popen([sys.executable, "-c", UPDATER, str(path), who, str(count)])
        for who in ("a", "b")
    ]
    for proc in procs:
        assert proc.wait(timeout=300) == 0
    history = load_posterior(path).history
    assert sorted((h["by"], h["k"]) for h in history) == sorted(
        (who, k) for who in ("a", "b") for k in range(count)
    )
    for who in ("a", "b"):  # each process's updates stay in its own order
        assert [h["k"] for h in history if h["by"] == who] == list(range(count))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["p.npz", "p.npz.lock"]


def test_update_posterior_starts_from_none_and_saves_nothing_when_the_update_fails(
    tmp_path: Path,
) -> None:
    path = tmp_path / "p.npz"
    seen: list[Posterior | None] = []

    def first(current: Posterior | None) -> Posterior:
        seen.append(current)
        return tiny_posterior()

    saved = update_posterior(path, first)
    assert seen == [None]
    assert load_posterior(path).history == saved.history

    def failing(current: Posterior | None) -> Posterior:
        raise SortsketchError("no examples")

    before = path.read_bytes()
    with pytest.raises(SortsketchError, match="no examples"):
        update_posterior(path, failing)
    assert path.read_bytes() == before


def test_save_posterior_refuses_to_replace_a_device(tmp_path: Path) -> None:
    with pytest.raises(SortsketchError) as info:
        save_posterior("/dev/null", tiny_posterior())
    assert str(info.value) == "/dev/null: not a regular file (a device); refusing to replace it"
    assert not Path("/dev/null").is_file()


def test_update_posterior_refuses_a_device_before_making_a_lock_file_beside_it(
    tmp_path: Path,
) -> None:
    os.mkfifo(tmp_path / "p.npz")
    with pytest.raises(SortsketchError) as info:
        update_posterior(tmp_path / "p.npz", lambda current: tiny_posterior())
    assert str(info.value) == (
        f"{tmp_path / 'p.npz'}: not a regular file (a FIFO); refusing to replace it"
    )
    assert os.listdir(tmp_path) == ["p.npz"]
    with pytest.raises(SortsketchError) as info:
        update_posterior(tmp_path / "none" / "p.npz", lambda current: tiny_posterior())
    assert str(info.value) == (
        f"{tmp_path / 'none' / 'p.npz'}: cannot write: no such folder '{tmp_path / 'none'}'"
    )
