"""Hole priors: from a distribution's arguments to a value grid and its weights.

- ``uniform(LO, HI, step=S)``: LO, LO+S, ... up to HI inclusive (1e-9 relative
  tolerance); ``bins=N``: N evenly spaced values from LO to HI inclusive.
- ``normal(MU, SIGMA, LO, HI, step=S | bins=N)``: the same grid, weight
  exp(-((v-MU)/SIGMA)^2 / 2), normalized.
- ``bernoulli(P)``: false, true with prior 1-P, P.
- ``categorical(V1, V2, ...)`` uniform, or ``categorical(V1: P1, ...)`` weighted.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sortsketch.language import ast

MAX_GRID_VALUES = 1_000_000
"""The most values one hole may have (the joint grid is their product)."""


class DistError(Exception):
    """A bad distribution; ``index`` is the argument it is about (None: the call)."""

    def __init__(self, message: str, index: int | None = None):
        super().__init__(message)
        self.index = index


@dataclass(frozen=True)
class Grid:
    """A hole's values, their prior, and a number hole's range."""

    values: tuple[ast.Value, ...]
    prior: np.ndarray  # shape (len(values),), sums to 1
    low: float | None = None
    high: float | None = None


def _number(value: object, what: str, index: int) -> float:
    if isinstance(value, bool) or not isinstance(value, float):
        raise DistError(f"{what} must be a number", index)
    if not math.isfinite(value):
        raise DistError(f"{what} must be finite", index)
    return value


def _range_grid(
    kind: str, lo: float, hi: float, step: float | None, bins: float | None, at: int
) -> np.ndarray:
    if hi < lo:
        raise DistError(f"{kind}: the upper bound {hi:g} is below the lower bound {lo:g}", at)
    if (step is None) == (bins is None):
        raise DistError(f"{kind} needs exactly one of step= or bins=")
    if step is not None:
        if step <= 0:
            raise DistError(f"{kind}: step must be positive, not {step:g}")
        count = (hi - lo) / step * (1 + 1e-9) + 1e-9  # inf when HI - LO overflows
        if not math.isfinite(count):
            raise DistError(f"{kind}: the range is too wide for a grid of step {step:g}")
        n = math.floor(count) + 1
        if n > MAX_GRID_VALUES:
            exact = (hi - lo) / step + 1  # the count without the rounding tolerance
            shown = f"{math.floor(exact)}" if exact < 1e15 else f"{exact:.3g}"
            raise DistError(f"{kind}: {shown} grid values is more than {MAX_GRID_VALUES}")
        # LO + k*S can overshoot HI by a rounding error (0.1 * 3 > 0.3): keep HI the bound
        return np.minimum(lo + step * np.arange(n, dtype=np.float64), hi)
    assert bins is not None
    if bins < 1 or bins != math.floor(bins):
        raise DistError(f"{kind}: bins must be a positive whole number, not {bins:g}")
    if bins > MAX_GRID_VALUES:
        raise DistError(f"{kind}: {bins:g} grid values is more than {MAX_GRID_VALUES}")
    return np.linspace(lo, hi, int(bins))


def _normalized(weights: np.ndarray) -> np.ndarray:
    with np.errstate(over="ignore"):
        total = float(weights.sum())
    if math.isinf(total):
        raise DistError("the weights add up to more than the largest number (1.8e308)")
    if not total > 0:
        raise DistError("the distribution gives no value a positive weight")
    return weights / total


def make_grid(
    kind: str,
    positional: list[ast.LiteralValue],
    keywords: dict[str, ast.LiteralValue],
    weights: list[ast.LiteralValue | None],
) -> Grid:
    """Build a hole's grid and prior; raise :class:`DistError` if the arguments are invalid."""
    if kind in ("uniform", "normal"):
        return _range_dist(kind, positional, keywords, weights)
    if keywords and kind in ("bernoulli", "categorical"):
        raise DistError(f"{kind} takes no keyword arguments")
    if kind == "bernoulli":
        return _bernoulli(positional, weights)
    if kind == "categorical":
        return _categorical(positional, weights)
    raise DistError(
        f"unknown distribution '{kind}' (use uniform, normal, bernoulli or categorical)"
    )


def _range_dist(
    kind: str,
    positional: list[ast.LiteralValue],
    keywords: dict[str, ast.LiteralValue],
    weights: list[ast.LiteralValue | None],
) -> Grid:
    """``uniform(LO, HI, ...)`` or ``normal(MU, SIGMA, LO, HI, ...)`` with ``step=`` or ``bins=``."""
    need = 2 if kind == "uniform" else 4
    names = ["LO", "HI"] if kind == "uniform" else ["MU", "SIGMA", "LO", "HI"]
    if len(positional) != need:
        raise DistError(
            f"{kind} takes {need} numbers ({', '.join(names)}) and step= or bins=, "
            f"got {len(positional)}"
        )
    if any(w is not None for w in weights):
        raise DistError(f"{kind} takes no weights")
    unknown = set(keywords) - {"step", "bins"}
    if unknown:
        raise DistError(f"{kind}: unknown argument '{sorted(unknown)[0]}'")
    nums = [_number(v, n, i) for i, (v, n) in enumerate(zip(positional, names, strict=True))]
    step = None if "step" not in keywords else _number(keywords["step"], "step", need)
    bins = None if "bins" not in keywords else _number(keywords["bins"], "bins", need)
    lo, hi = nums[-2], nums[-1]
    values = _range_grid(kind, lo, hi, step, bins, need - 1)
    if kind == "uniform":
        prior = np.full(len(values), 1.0 / len(values))
    else:
        prior = _normal_prior(values, mu=nums[0], sigma=nums[1])
    return Grid(tuple(float(v) for v in values), prior, lo, hi)


def _normal_prior(values: np.ndarray, mu: float, sigma: float) -> np.ndarray:
    """exp(-((v-MU)/SIGMA)^2 / 2) over ``values``, shape ``(n_values,)``, normalized."""
    if sigma <= 0:
        raise DistError(f"normal: SIGMA must be positive, not {sigma:g}", 1)
    with np.errstate(over="ignore"):  # far from MU the weight is 0, as it should be
        return _normalized(np.exp(-(((values - mu) / sigma) ** 2) / 2))


def _bernoulli(positional: list[ast.LiteralValue], weights: list[ast.LiteralValue | None]) -> Grid:
    """``bernoulli(P)``: false and true with prior 1-P and P."""
    if len(positional) != 1 or weights[0] is not None:
        raise DistError("bernoulli takes one probability P")
    p = _number(positional[0], "P", 0)
    if not 0 <= p <= 1:
        raise DistError(f"bernoulli: P must lie in [0, 1], not {p:g}", 0)
    return Grid((False, True), _normalized(np.array([1 - p, p])))


def _categorical(
    positional: list[ast.LiteralValue], weights: list[ast.LiteralValue | None]
) -> Grid:
    """``categorical(V1, V2, ...)``, uniform, or ``categorical(V1: P1, ...)``, weighted."""
    _check_categories(positional)
    weighted = [w is not None for w in weights]
    if any(weighted) and not all(weighted):
        raise DistError("categorical: give a weight for every value or for none")
    if all(weighted):
        w = np.array([_number(x, "a weight", i) for i, x in enumerate(weights)])
        if (w < 0).any():
            raise DistError("categorical: weights must not be negative", int(np.argmax(w < 0)))
        prior = _normalized(w)
    else:
        prior = np.full(len(positional), 1.0 / len(positional))
    return Grid(tuple(v for v in positional if not isinstance(v, tuple)), prior)


def _check_categories(positional: list[ast.LiteralValue]) -> None:
    """A categorical's values: at least one, no lists, one type, each once."""
    if not positional:
        raise DistError("categorical needs at least one value")
    if any(isinstance(v, tuple) for v in positional):
        raise DistError("categorical values must be numbers, bools or strings")
    if len(positional) > MAX_GRID_VALUES:
        raise DistError(f"categorical: {len(positional)} values is more than {MAX_GRID_VALUES}")
    first = type(positional[0])
    seen: set[object] = set()  # one type, so == is the language's equality (0 == -0)
    for i, v in enumerate(positional):
        if type(v) is not first:
            raise DistError("categorical values must all have one type", i)
        if v in seen:
            raise DistError(f"categorical: value {_show(v)} is listed twice", i)
        seen.add(v)


def _show(v: object) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f'"{v}"'
    return f"{v:g}" if isinstance(v, float) else str(v)


def default_init(grid: Grid) -> ast.Value:
    """The grid value of highest prior, ties to the first in grid order."""
    return grid.values[int(np.argmax(grid.prior))]
