"""Reading what an input reads: a constant, ``{ uniform | normal | choice | probability }``
with ``mirror``, ``missing`` and ``pauses``, checked against the input's kind."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from sortsketch.simulation.scenario.checks import (
    BadKeyError,
    as_duration,
    as_finite,
    as_number,
    as_probability,
    shown,
)
from sortsketch.simulation.scenario.model import Distribution, Pauses

__all__ = ["read_distribution", "read_pauses"]


_DIST_KEYS = {"uniform", "normal", "choice", "mirror", "missing", "pauses", "probability"}


def read_distribution(path: Sequence[str], value: Any, kind: str) -> Distribution:
    """An input's distribution; ``kind`` is the input's (number, bool, event)."""
    if isinstance(value, bool):
        if kind == "number":
            raise BadKeyError(path, f"input {path[-1]} is a number, not {shown(value)}")
        return Distribution("constant", value=value)
    if isinstance(value, (int, float)):
        if kind != "number":
            raise BadKeyError(path, f"input {path[-1]} is a {kind}: give true, false or "
                             "{ probability = P }")
        return Distribution("constant", value=float(value))
    if not isinstance(value, dict):
        raise BadKeyError(path, f"a distribution must be a number or a table, not {shown(value)}")
    unknown = sorted(set(value) - _DIST_KEYS)
    if unknown:
        raise BadKeyError((*path, unknown[0]), f"unknown distribution key '{unknown[0]}' "
                                        f"(keys: {', '.join(sorted(_DIST_KEYS))})")
    shape = _shape(path, value, kind)
    if shape == "probability":
        if set(value) - {"probability"}:
            raise BadKeyError(path, "a probability distribution takes no other keys")
        return Distribution("probability", a=as_probability((*path, shape), value[shape],
                                                          "probability"))
    a, b, values = _parameters((*path, shape), shape, value[shape])
    mirror = value.get("mirror", False)
    if not isinstance(mirror, bool):
        raise BadKeyError((*path, "mirror"), f"mirror must be true or false, not {shown(mirror)}")
    missing = as_probability((*path, "missing"), value.get("missing", 0.0), "missing")
    pauses = None
    if "pauses" in value:
        pauses = read_pauses((*path, "pauses"), value["pauses"], kind)
    return Distribution(shape, a, b, values=values, mirror=mirror, missing=missing, pauses=pauses)


def _shape(path: Sequence[str], value: dict[str, Any], kind: str) -> str:
    """The one shape key of the distribution table ``value`` (``uniform``, ``normal``,
    ``choice`` or ``probability``), checked to suit an input of ``kind``."""
    shapes = [k for k in ("uniform", "normal", "choice", "probability") if k in value]
    if len(shapes) != 1:
        raise BadKeyError(path, "a distribution needs exactly one of uniform, normal, choice, "
                         f"probability (got {', '.join(shapes) or 'none'})")
    shape = shapes[0]
    if kind != "number" and shape != "probability":
        raise BadKeyError(path, f"input {path[-1]} is a {kind}: its distribution is "
                         "{ probability = P }")
    if kind == "number" and shape == "probability":
        raise BadKeyError(path, f"input {path[-1]} is a number: probability is for bool and event inputs")
    return shape


def _parameters(
    at: Sequence[str], shape: str, spec: Any
) -> tuple[float, float, tuple[float, ...]]:
    """``(a, b, values)`` of a number distribution: a choice's values, or the bounds of a
    uniform / the mean and SD of a normal."""
    if shape == "choice":
        if not isinstance(spec, list) or not spec:
            raise BadKeyError(at, "choice must be a non-empty list of numbers")
        return 0.0, 0.0, tuple(as_number(at, v, "a choice") for v in spec)
    if not isinstance(spec, list) or len(spec) != 2:
        raise BadKeyError(at, f"{shape} must be a list of two numbers, not {shown(spec)}")
    a, b = (as_finite(at, v, shape) for v in spec)
    if shape == "uniform" and not a <= b:
        raise BadKeyError(at, f"uniform needs LOW <= HIGH, not [{a:g}, {b:g}]")
    if shape == "normal" and not b >= 0:
        raise BadKeyError(at, f"normal needs a standard deviation >= 0, not {b:g}")
    return a, b, ()


def read_pauses(path: Sequence[str], value: Any, kind: str) -> Pauses:
    """``pauses = { probability, ms, value }`` of an input of ``kind``."""
    if not isinstance(value, dict):
        raise BadKeyError(path, "pauses must be a table { probability, ms, value }")
    unknown = sorted(set(value) - {"probability", "ms", "value"})
    if unknown or set(value) != {"probability", "ms", "value"}:
        raise BadKeyError(path, "pauses takes exactly probability, ms and value")
    inner = read_distribution((*path, "value"), value["value"], kind)
    if inner.pauses is not None:
        raise BadKeyError((*path, "value"), "a pause's value cannot pause again")
    return Pauses(
        as_probability((*path, "probability"), value["probability"], "probability"),
        as_duration((*path, "ms"), value["ms"], "a pause's length"),
        inner,
    )
