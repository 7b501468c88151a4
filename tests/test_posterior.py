"""Posterior files: round trip, atomic replacement, and clear errors for bad files."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from tiny_sketch import TINY

from sortsketch.engine.vectorized import HoleGrid, VectorizedEngine
from sortsketch.errors import SortsketchError, UsageError
from sortsketch.language import compile_source, load
from sortsketch.repair import Example, joint_prior
from sortsketch.repair.pipeline import repair
from sortsketch.repair.posterior import (
    Posterior,
    forgotten,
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


# Forgetting (the forgetting factor λ) and the recorded settings ------------------------

THREE = """program three;
tick 100;
states "lo", "hi";
input x: number;
hole level ~ categorical(1: 1, 2: 2, 3: 1) = 1;
transition {
  if (x > level) { return "hi"; }
  return "lo";
}
"""
THREE_X = np.array([0.0, 1.5, 2.5, 3.5])


def _three_example(level: int) -> Example:
    """A trace that level ``level`` reproduces exactly (overlaps by level, 4 ticks:
    want 1 -> 1, .75, .5; want 2 -> .75, 1, .75; want 3 -> .5, .75, 1)."""
    want = ["hi" if x > level else "lo" for x in THREE_X]
    return Example({"x": THREE_X}, len(THREE_X), want)


def test_a_tempered_update_on_a_three_point_grid_is_the_hand_computed_one() -> None:
    program = compile_source(THREE, "three.sks")
    prior = Posterior.prior_of(program, np.array([0.6, 0.3, 0.1]))
    prior.history = [{"method": "bayes"}]
    # base prior 1:2:1 = (.25, .5, .25); overlaps of levels 1, 2, 3 with want-2: .75, 1, .75
    want = np.array([0.75 * np.sqrt(0.6 * 0.25), 1.0 * np.sqrt(0.3 * 0.5),
                     0.75 * np.sqrt(0.1 * 0.25)])
    want /= want.sum()  # = (.3648, .4863, .1489)
    outcome = repair(program, [_three_example(2)], current={"level": 1}, prior=prior, forget=0.5,
                     decision="map")
    assert isinstance(outcome.posterior, Posterior)
    np.testing.assert_allclose(outcome.posterior.probs, want, rtol=1e-12)
    assert (outcome.verdict, outcome.holes) == ("repaired", {"level": 2})
    assert outcome.posterior.settings == {"forget": 0.5}
    assert outcome.posterior.history[-1]["forget"] == 0.5
    # without forgetting: (.6 x .75, .3 x 1, .1 x .75) / .825, and level 1 stays the MAP
    plain = repair(program, [_three_example(2)], current={"level": 1}, prior=prior,
                   decision="map")
    assert isinstance(plain.posterior, Posterior)
    np.testing.assert_allclose(plain.posterior.probs, np.array([0.45, 0.3, 0.075]) / 0.825)
    assert (plain.verdict, plain.holes, plain.posterior.settings) == ("kept", {"level": 1}, {})
    assert "forget" not in plain.posterior.history[-1]


def test_forgetting_keeps_the_extremes_exact() -> None:
    base = np.array([0.25, 0.5, 0.25])
    probs = np.array([0.7, 0.0, 0.3])
    np.testing.assert_array_equal(forgotten(probs, base, 1.0), probs)
    np.testing.assert_allclose(forgotten(probs, base, 0.0), base)
    half = forgotten(probs, base, 0.5)
    assert half[1] == 0.0  # ruled out stays ruled out
    np.testing.assert_allclose(half, np.array([np.sqrt(0.7 * 0.25), 0, np.sqrt(0.3 * 0.25)])
                               / (np.sqrt(0.7 * 0.25) + np.sqrt(0.3 * 0.25)))
    with pytest.raises(UsageError, match="from 0 to 1"):
        forgotten(probs, base, 1.5)


def _updates_to_follow_a_change(forget: float) -> tuple[list[int], int]:
    """Three traces that want level 1 (the quiet room), then traces that want 3: the MAP
    after each of the first three, and how many of the later ones it takes to reach 3
    (the posterior's own movement, so the paper's MAP decision)."""
    program = compile_source(THREE, "three.sks")
    engine = VectorizedEngine(program)
    posterior, holes = None, {"level": 2}
    quiet = []
    for _ in range(3):
        out = repair(program, [_three_example(1)], current=holes, prior=posterior,
                     engine=engine, forget=forget, decision="map")
        posterior, holes = out.posterior, out.holes
        quiet.append(int(holes["level"]))
    for k in range(1, 20):
        out = repair(program, [_three_example(3)], current=holes, prior=posterior,
                     engine=engine, forget=forget, decision="map")
        posterior, holes = out.posterior, out.holes
        if holes["level"] == 3:
            return quiet, k
    return quiet, 20


def test_forgetting_follows_a_change_sooner_and_learns_the_first_room_as_well() -> None:
    quiet_plain, plain = _updates_to_follow_a_change(1.0)
    quiet_forget, forget = _updates_to_follow_a_change(0.8)
    # the first room is learnt on the same traces (the prior's 2 over 1 is outvoted by
    # the third trace either way) ...
    assert quiet_plain == quiet_forget == [2, 2, 1]
    # ... and the change is followed sooner: the old room's traces count 0.8^k times
    assert plain >= 4
    assert forget < plain


def test_strong_forgetting_caps_the_evidence_and_can_keep_the_priors_choice() -> None:
    # λ = 0.5 counts at most 1/(1-λ) = 2 traces: on traces this weak (overlap 0.75 against
    # 1) the prior's 2:1 for level 2 is never outvoted (log-odds fixed point
    # log 2 + 2 log 0.75 > 0), which is why the default is λ = 1
    quiet, _ = _updates_to_follow_a_change(0.5)
    assert quiet == [2, 2, 2]


def test_the_recorded_settings_are_read_back_and_older_files_read_as_the_defaults(
    tmp_path: Path,
) -> None:
    path = tmp_path / "p.npz"
    post = tiny_posterior()
    post.settings = {"forget": 0.5}
    save_posterior(path, post)
    loaded = load_posterior(path)
    assert (loaded.settings, loaded.forget, loaded.feedback_error) == ({"forget": 0.5}, 0.5, 0.0)
    # a file written before settings were recorded: no "settings" in its metadata
    old = tmp_path / "old.npz"
    _rewrite_meta(path, old, lambda meta: {k: v for k, v in meta.items() if k != "settings"})
    older = load_posterior(old)
    assert (older.settings, older.forget, older.feedback_error) == ({}, 1.0, 0.0)
    np.testing.assert_array_equal(older.probs, post.probs)


@pytest.mark.parametrize(
    ("settings", "message"),
    [
        ([0.5], "'settings' is not an object"),
        ({"forget": 2}, "setting 'forget' is 2, out of range"),
        ({"feedback_error": 1.0}, "setting 'feedback_error' is 1.0, out of range"),
        ({"forget": "0.5"}, "setting 'forget' is '0.5', out of range"),
        ({"lambda": 0.5}, "setting 'lambda' is unknown"),
    ],
)
def test_bad_recorded_settings_are_a_clear_error(
    tmp_path: Path, settings: object, message: str
) -> None:
    path = tmp_path / "p.npz"
    save_posterior(path, tiny_posterior())
    bad = tmp_path / "bad.npz"
    _rewrite_meta(path, bad, lambda meta: {**meta, "settings": settings})
    with pytest.raises(SortsketchError, match=message):
        load_posterior(bad)


def _rewrite_meta(src: Path, dst: Path, change: Callable[[dict], dict]) -> None:
    with np.load(src) as archive:
        probs = archive["probs"]
        meta = json.loads(archive["meta"].tobytes().decode())
    np.savez(dst, probs=probs,
             meta=np.frombuffer(json.dumps(change(meta)).encode(), dtype=np.uint8))


def test_a_searched_grid_forgets_per_hole_factor_as_the_dense_one_does() -> None:
    from sortsketch.repair.particles import FactorPosterior

    program = compile_source(THREE, "three.sks")
    prior = FactorPosterior.prior_of(program)
    prior.factors = [np.array([0.6, 0.3, 0.1])]
    prior.history = [{"method": "bayes"}]
    outcome = repair(program, [_three_example(2)], current={"level": 1}, prior=prior,
                     forget=0.5, algorithm="coordinate")
    assert isinstance(outcome.posterior, FactorPosterior)
    # one hole: its conditional is the whole posterior, the same as the dense update's
    want = np.array([0.75 * np.sqrt(0.6 * 0.25), 1.0 * np.sqrt(0.3 * 0.5),
                     0.75 * np.sqrt(0.1 * 0.25)])
    np.testing.assert_allclose(outcome.posterior.factors[0], want / want.sum(), rtol=1e-9)
    assert outcome.posterior.settings == {"forget": 0.5}
    assert outcome.holes == {"level": 2}
