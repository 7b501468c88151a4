"""What the command groups share: flag types and flags, ``--set`` parsing, value formatting.

Every module of :mod:`sortsketch.cli` imports from here; this module imports no command
group, so there is no cycle.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable, Sequence
from typing import Any

from sortsketch.errors import UsageError
from sortsketch.language import Program
from sortsketch.repair.decision import DECISIONS, MAX_SHARPNESS, SHARPNESS_DEFAULT

__all__ = [
    "COUNT",
    "SECONDS",
    "SEED",
    "WINDOW_MS",
    "add_robust_flags",
    "add_set_flag",
    "add_window_flag",
    "add_without_flag",
    "bounded",
    "fmt_ms",
    "fmt_value",
    "parse_sets",
    "print_json",
    "print_timeline",
    "screen_address",
]


def fmt_value(v: object) -> str:
    """A hole or signal value as it is written in a sketch."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        return str(int(v)) if v.is_integer() and abs(v) < 1e15 else repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    return str(v)


def fmt_ms(t: float) -> str:
    """A time in ms: ``250`` for a whole number, else in ``%g`` form."""
    return str(int(t)) if float(t).is_integer() else f"{t:g}"


def print_json(obj: Any) -> None:
    """Write ``obj`` to stdout as one compact line of strict JSON (no NaN)."""
    sys.stdout.write(json.dumps(obj, separators=(",", ":"), allow_nan=False) + "\n")


def print_timeline(program: Program, states: Sequence[str]) -> None:
    """Write a state trace as CSV lines ``t_ms,state``, one per tick."""
    out = sys.stdout
    for t, s in enumerate(states):
        out.write(f"{fmt_ms(t * program.tick_ms)},{s}\n")


def bounded(
    kind: type[int] | type[float], low: float, high: float, *, above: bool = False
) -> Callable[[str], Any]:
    """An argparse ``type=``: a finite ``kind`` number in ``[low, high]`` (``(low, high]``
    with ``above``); anything else is a one-line usage error naming the range."""
    def parse(text: str) -> Any:
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        finite = not isinstance(value, float) or math.isfinite(value)
        if not finite or not (value > low if above else value >= low) or value > high:
            opening = "(" if above else "["
            raise argparse.ArgumentTypeError(
                f"{text} is outside {opening}{fmt_value(float(low))}, {fmt_value(float(high))}]"
            )
        return value

    parse.__name__ = kind.__name__  # argparse names the type in its messages
    return parse


SEED = bounded(int, 0, 2**32 - 1)
"""A random seed: numpy's generators take any non-negative integer; 32 bits is plenty."""
COUNT = bounded(int, 1, 100_000)
"""How many runs, iterations or traces."""
SECONDS = bounded(float, 0, 24 * 3600, above=True)
"""A duration in seconds: positive, at most a day."""
WINDOW_MS = bounded(float, 0, 3600 * 1000)
"""The correction window in ms: from 0 to an hour."""


def add_set_flag(p: argparse.ArgumentParser) -> None:
    """``--set NAME=VALUE`` (repeatable), read by :func:`parse_sets`."""
    p.add_argument(
        "--set",
        dest="sets",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="set a hole (repeatable), e.g. --set useAvgOp=true --set maxEngagedAngle=30",
    )


def add_window_flag(p: argparse.ArgumentParser) -> None:
    """``--window-ms MS``: how far back a Next tap corrects (the paper does not give W; ours is 2 s)."""
    from sortsketch.repair.corrections import DEFAULT_WINDOW_MS

    p.add_argument(
        "--window-ms",
        type=WINDOW_MS,
        default=DEFAULT_WINDOW_MS,
        metavar="MS",
        help=f"how far back a Next tap corrects (default {DEFAULT_WINDOW_MS:g}; the paper gives no W)",
    )


FORGET = bounded(float, 0, 1)
"""The forgetting factor λ: from 0 (forget every past trace) to 1 (the paper's)."""

FEEDBACK_ERROR = bounded(float, 0, 0.99)
"""The feedback-error rate ε: from 0 (the paper's) to 0.99 (a tap says almost nothing)."""

SHARPNESS = bounded(float, 0, MAX_SHARPNESS)
"""The expected-overlap decision's β: 0 (the prior alone) to 1000 (almost the mode)."""


def add_robust_flags(p: argparse.ArgumentParser) -> None:
    """``--forget LAMBDA``, ``--feedback-error EPS``, ``--decision`` and ``--sharpness B``
    (see :func:`sortsketch.repair.pipeline.repair`); ``None`` when not given: the saved
    posterior's own settings, else the paper's."""
    p.add_argument(
        "--forget", type=FORGET, default=None, metavar="LAMBDA",
        help="forgetting factor in [0, 1]: before each update the posterior is flattened "
        "towards the sketch's prior (prior^LAMBDA x sketch prior^(1-LAMBDA)), so old traces "
        "fade after a change (default: what the prior's file records, else 1, the paper's)",
    )
    p.add_argument(
        "--feedback-error", type=FEEDBACK_ERROR, default=None, metavar="EPS",
        help="rate in [0, 0.99] at which a tap is taken to be wrong: the likelihood is "
        "(1-EPS) x overlap with the corrected trace + EPS x overlap with the recorded one "
        "(default: what the prior's file records, else 0, the paper's)",
    )
    p.add_argument(
        "--decision", choices=DECISIONS, default=None,
        help="which holes to run after a Bayes update: map, the posterior's mode (the "
        "paper's), or expected, those with the highest expected overlap under the posterior "
        "(default: what the prior's file records, else expected where the grid is "
        "enumerated and map on a searched one)",
    )
    p.add_argument(
        "--sharpness", type=SHARPNESS, default=None, metavar="B",
        help=f"with --decision expected: count each trace as B observations when taking the "
        f"expectation (0 to {MAX_SHARPNESS:g}; default: what the prior's file records, else "
        f"{SHARPNESS_DEFAULT:g})",
    )


def add_without_flag(p: argparse.ArgumentParser) -> None:
    """``--without INPUT`` (repeatable): run as if that input were absent."""
    p.add_argument(
        "--without",
        action="append",
        default=[],
        metavar="INPUT",
        help="run as if this input never fired / were absent (repeatable)",
    )


def parse_sets(program: Program, sets: Sequence[str]) -> dict[str, Any]:
    """``--set NAME=VALUE`` flags → the checked values of just the holes they name.

    Bind them over a base (``program.bind(...)`` for the sketch's initial holes, or a
    recording's own holes) with ``{**base, **parse_sets(...)}``.
    """
    overrides: dict[str, Any] = {}
    for item in sets:
        name, eq, text = item.partition("=")
        if not eq or not name:
            raise UsageError(f"--set takes NAME=VALUE, not '{item}'")
        overrides[name.strip()] = program.hole(name.strip()).parse_value(text.strip())
    return overrides


def screen_address(spec: str) -> tuple[str, int]:
    """``--screen HOST:PORT`` → ``(host, port)``; anything else is a usage error."""
    host, _, port = spec.rpartition(":")
    if not host or not port.isdigit():
        raise UsageError(f"--screen must be HOST:PORT, got '{spec}'")
    return host, int(port)
