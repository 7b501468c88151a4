"""Repair (paper Alg. 2 and 3) on a tiny sketch whose numbers can be worked by hand.

The sketch has a 2 x 3 grid (a bernoulli hole and a weighted categorical), so
the prior, the overlaps and the posterior are written out below and compared
with :func:`search`, :func:`bayes` and :func:`bayes_update`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from tiny_sketch import TINY

from sortsketch.engine.interpreter import run_trace
from sortsketch.engine.vectorized import HoleGrid, VectorizedEngine
from sortsketch.language import compile_source
from sortsketch.repair import Example, RepairError, bayes, bayes_update, joint_prior, search
from sortsketch.repair.corrections import overlap
from sortsketch.repair.posterior import Posterior, load_posterior, save_posterior

PROGRAM = compile_source(TINY, "tiny.sks")
X = np.array([0.0, 1.5, 2.5, 3.5, 2.5, 0.5, 1.5, 3.5])
N = len(X)


def example(target: list[str], x: np.ndarray = X) -> Example:
    return Example({"x": x}, len(x), target)


def hand_overlaps(ex: Example) -> np.ndarray:
    """Overlap of each grid point, from the interpreter, in grid order (level fastest)."""
    out = []
    for above in (False, True):
        for level in (1.0, 2.0, 3.0):
            states = run_trace(PROGRAM, ex.inputs, ex.n_ticks, {"above": above, "level": level})
            out.append(overlap(states.states, ex.target))
    return np.array(out)


def test_the_joint_prior_is_the_product_of_the_holes_priors_in_grid_order() -> None:
    # above: false 0.7, true 0.3; level: 1 -> 0.25, 2 -> 0.5, 3 -> 0.25
    expected = np.array([0.7 * 0.25, 0.7 * 0.5, 0.7 * 0.25, 0.3 * 0.25, 0.3 * 0.5, 0.3 * 0.25])
    np.testing.assert_allclose(joint_prior(PROGRAM), expected, rtol=1e-12)


def test_bayes_posterior_is_prior_times_overlap_normalized() -> None:
    target = ["lo", "hi", "hi", "hi", "hi", "lo", "hi", "hi"]  # "x > 1" would be perfect
    ex = example(target)
    ov = hand_overlaps(ex)
    prior = joint_prior(PROGRAM)
    expected = prior * ov / (prior * ov).sum()
    repaired, post = bayes(VectorizedEngine(PROGRAM), [ex], prior)
    np.testing.assert_allclose(post, expected, rtol=1e-12)
    # above=true, level=1 fits perfectly, but level=2 (6/8 ticks) has twice its prior
    assert ov[3] == 1.0 and ov[4] == 0.75
    assert repaired.index == int(np.argmax(expected)) == 4
    assert repaired.holes == {"above": True, "level": 2.0}
    assert repaired.overlap == [0.75]


def test_search_maximizes_summed_overlap_ties_to_the_first_grid_point() -> None:
    # x never lies in (1, 2] or (2, 3) long enough to tell level 2 from 3 under x > level
    x = np.array([0.0, 0.5, 3.5, 3.5, 0.0])
    ex1 = example(["lo", "lo", "hi", "hi", "lo"], x)
    ex2 = example(["lo", "lo", "hi", "lo", "lo"], x)
    total = hand_overlaps(ex1) + hand_overlaps(ex2)
    best = np.flatnonzero(total == total.max())
    assert len(best) > 1  # a real tie
    repaired = search(VectorizedEngine(PROGRAM), [ex1, ex2])
    assert repaired.index == best[0]
    np.testing.assert_allclose(repaired.scores, total)
    assert repaired.overlap == [hand_overlaps(ex1)[best[0]], hand_overlaps(ex2)[best[0]]]


def test_bayes_ties_go_to_the_first_grid_point() -> None:
    x = np.array([0.0, 0.5, 3.5, 3.5, 0.0])
    ex = example(["lo", "lo", "hi", "hi", "lo"], x)
    uniform = np.full(6, 1 / 6)
    repaired, post = bayes(VectorizedEngine(PROGRAM), [ex], uniform)
    best = np.flatnonzero(post == post.max())
    assert len(best) > 1 and repaired.index == best[0]


def test_zero_posterior_mass_raises_and_keeps_the_prior() -> None:
    target = ["hi"] * N
    ex = example(target, np.full(N, 10.0))
    ov = hand_overlaps(ex)
    zero = np.flatnonzero(ov == 0)
    assert len(zero) > 0
    prior = np.zeros(6)
    prior[zero] = 1.0 / len(zero)
    kept = prior.copy()
    with pytest.raises(RepairError, match="zero posterior mass"):
        bayes(VectorizedEngine(PROGRAM), [ex], prior)
    np.testing.assert_array_equal(prior, kept)
    with pytest.raises(RepairError, match="zero posterior mass"):
        bayes_update(prior, ov)


def test_a_prior_of_another_size_is_a_repair_error() -> None:
    with pytest.raises(RepairError, match="5 grid points but the grid has 6"):
        bayes_update(np.full(5, 0.2), np.ones(6))


def test_no_traces_is_a_repair_error() -> None:
    engine = VectorizedEngine(PROGRAM)
    with pytest.raises(RepairError):
        search(engine, [])
    with pytest.raises(RepairError):
        bayes(engine, [], joint_prior(PROGRAM))


def test_bayes_over_two_traces_equals_two_updates_chained_through_a_saved_posterior(
    tmp_path: Path,
) -> None:
    rng = np.random.default_rng(3)
    x1, x2 = rng.uniform(0, 4, 30), rng.uniform(0, 4, 30)
    t1 = ["hi" if v > 1 else "lo" for v in x1]
    t2 = ["hi" if v > 1 and rng.random() < 0.9 else "lo" for v in x2]
    ex1, ex2 = example(t1, x1), example(t2, x2)
    engine = VectorizedEngine(PROGRAM)
    both, post_both = bayes(engine, [ex1, ex2], joint_prior(PROGRAM))
    _, post1 = bayes(engine, [ex1], joint_prior(PROGRAM))
    path = tmp_path / "post.npz"
    save_posterior(path, Posterior.prior_of(PROGRAM, post1))
    loaded = load_posterior(path)
    loaded.check_for(PROGRAM, str(path))
    chained, post2 = bayes(engine, [ex2], loaded.probs)
    np.testing.assert_allclose(post2, post_both, rtol=1e-12)
    assert chained.index == both.index


def test_repair_on_a_regridded_engine_uses_that_grid() -> None:
    grid = HoleGrid(("above", "level"), ((True,), (0.5, 1.0, 2.0, 3.0)))
    x = np.array([0.0, 0.7, 1.5, 0.7, 3.5])
    ex = example(["lo", "hi", "hi", "hi", "hi"], x)
    repaired = search(VectorizedEngine(PROGRAM, grid), [ex])
    assert repaired.holes == {"above": True, "level": 0.5}
    assert joint_prior(PROGRAM, grid).shape == (4,)
