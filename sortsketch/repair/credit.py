"""Credit assignment for feedback taps: a distribution over the person's delay, not a window.

The paper's implicit correction (Alg. 1, :func:`~sortsketch.repair.corrections.implicit_correction`)
reads a "Next" tap as "the transition should have happened up to W before the
tap", with a fixed window W. Here a tap is evidence about *when* the missed
transition should have happened: the person wanted it ``d`` ticks before they
tapped, with ``d`` drawn from a delay distribution (:class:`DelayPrior`), and
the likelihood of a hole setting marginalises over ``d``.

**The model.** Tap ``k`` at tick ``i_k`` moves the recorded state from ``a`` to
``b``; under delay ``d_k`` the desired trace holds ``b`` on ticks
``i_k - d_k .. i_k - 1`` (never before the robot entered ``a``: the delay is
conditioned on ``d_k <= i_k - start``, where the recorded run of ``a``
started). Given the holes, the taps' delays are independent. With the paper's
likelihood (the overlap, Eq. 3, a sum over ticks), the marginal over every
tap's delay is, by linearity, the overlap against a *soft* desired trace:

    E_d[overlap(c, o(d))] = (1/T) sum_t q_t[c_t],

where ``q_t[s]`` is the probability that tick ``t`` of the desired trace is
``s`` (:func:`credit_correction`, shape ``(T, S)``; taps applied in tick order,
a later one overwriting an earlier one where they meet, as Alg. 1 does). So
every grid point is scored from the vectorized engine's per-point traces once
(:func:`expected_overlap`), with no repair per delay. "Go back" taps keep
Alg. 1's reading (the run the wrong transition started is undone): the
transition they blame is the recorded one, whose time is known.

**Why the prior is broad and flat, with a floor.** The taps alone do not say
how long the person took: a sketch whose debounce window makes it late
explains a Next tap as well as a timely one with a slower person. What breaks
the tie is that a sketch cannot switch before its inputs change. A delay prior
that reaches past the plausible delays (uniform over 0.5–4 s,
:meth:`DelayPrior.broad`) asks for the transition earlier than it could be
made, and the best grid point is then the one that switches as soon as the
inputs allow, without the reward a fixed window gives a hair-trigger setting
for switching on noise seconds earlier (the expected overlap of a too-early
tick is at most its probability). The floor (:data:`MIN_DELAY_MS`) is what
every person needs to see, decide and reach the button: with no mass below
it, the ticks just before a tap are the tap's state for certain, and a sketch
that is late by a debounce no longer explains a tap as a fast reaction.

**Refined from the taps** (:func:`observed_delays`, :meth:`DelayPrior.updated`):
after a repair, each Next tap's delay is read off the repaired program's own
trace (on the tap-free inputs): the ticks between its transition into ``b``
and the tap. These counts update a Dirichlet over the delay grid (the prior
worth :data:`PRIOR_WEIGHT` taps); its posterior predictive is the next
session's delay distribution. It is saved beside the holes' posterior
(:func:`delay_path`, :func:`save_delay_prior`, :func:`load_delay_prior`).
The delays read off a repaired program are as confounded as the taps: they
are right where the inputs pin the transition down (a step the sketch can
only follow) and carry the program's own lateness elsewhere, so the refined
prior is no better a reading than the broad one (README, "Credit assignment").
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from sortsketch.engine.vectorized import GridRun
from sortsketch.errors import SortsketchError, UsageError
from sortsketch.limits import read_input_bytes
from sortsketch.repair.corrections import FeedbackKind, LengthMismatchError, fired_rows
from sortsketch.traces.recording import write_json_atomic

__all__ = [
    "DELAY_FORMAT",
    "MAX_DELAY_MS",
    "MIN_DELAY_MS",
    "PRIOR_WEIGHT",
    "DelayPrior",
    "credit_correction",
    "delay_path",
    "expected_overlap",
    "expected_overlap_of_states",
    "load_delay_prior",
    "observed_delays",
    "save_delay_prior",
]

MAX_DELAY_MS = 4000.0
"""The longest delay between the moment a person wanted a transition and their tap."""

MIN_DELAY_MS = 500.0
"""The shortest: a person has to see that the robot missed the transition, decide and reach
the button (a choice reaction of about 0.35-0.5 s before any movement). The same for every
task; no delay below it has prior mass."""

PRIOR_WEIGHT = 5.0
"""How many taps the broad prior counts for: a session's taps soon outweigh it."""

DELAY_FORMAT = "sortsketch-delays"
DELAY_VERSION = 1
MAX_DELAY_FILE_BYTES = 1 << 20


@dataclass(frozen=True, eq=False)
class DelayPrior:
    """A Dirichlet over the person's delay in ticks, ``0 .. len(counts) - 1``.

    Delays below the first positive count (the floor, :attr:`min_ticks`) have no
    prior mass and stay without: an observed delay below it counts at it.

    Attributes:
        tick_ms: the tick the delays are counted in.
        counts: pseudo-counts per delay, shape ``(D + 1,)``, all >= 0, zero
            exactly below the floor.
        taps: how many observed delays the counts hold beyond the prior's.
    """

    tick_ms: float
    counts: np.ndarray
    taps: int = 0

    @classmethod
    def broad(cls, tick_ms: float) -> DelayPrior:
        """The prior before any tap: uniform over ``MIN_DELAY_MS .. MAX_DELAY_MS``,
        worth :data:`PRIOR_WEIGHT` taps.

        Raises:
            UsageError: a non-positive tick.
        """
        if not (math.isfinite(tick_ms) and tick_ms > 0):
            raise UsageError(f"the tick must be a positive number of ms, got {tick_ms}")
        n = math.floor(MAX_DELAY_MS / tick_ms + 0.5) + 1
        floor = min(math.floor(MIN_DELAY_MS / tick_ms + 0.5), n - 1)
        counts = np.zeros(n)
        counts[floor:] = PRIOR_WEIGHT / (n - floor)
        return cls(float(tick_ms), counts, 0)

    @property
    def probs(self) -> np.ndarray:
        """The posterior predictive delay distribution, shape ``(D + 1,)``, sums to 1."""
        return self.counts / self.counts.sum()

    @property
    def min_ticks(self) -> int:
        """The floor: the shortest delay with prior mass, in ticks."""
        return int(np.flatnonzero(self.counts > 0)[0])

    @property
    def max_ticks(self) -> int:
        """``D``: the longest delay on the grid, in ticks."""
        return len(self.counts) - 1

    def mean_ms(self) -> float:
        """The predictive mean delay in ms."""
        return float(np.dot(self.probs, np.arange(len(self.counts)))) * self.tick_ms

    def median_ms(self) -> float:
        """The predictive median delay in ms (the first delay whose CDF reaches 1/2)."""
        return float(np.searchsorted(np.cumsum(self.probs), 0.5)) * self.tick_ms

    def updated(self, delays: Sequence[int]) -> DelayPrior:
        """The Dirichlet posterior after observing ``delays`` (ticks; those past ``D`` count
        at ``D``, those below the floor at the floor)."""
        counts = self.counts.copy()
        for d in delays:
            counts[min(max(int(d), self.min_ticks), self.max_ticks)] += 1.0
        return DelayPrior(self.tick_ms, counts, self.taps + len(delays))


def _run_start(states: Sequence[str], i: int) -> int:
    """The first tick of the recorded run that ends at ``i - 1``."""
    start = i - 1
    while start > 0 and states[start - 1] == states[i - 1]:
        start -= 1
    return start


def _tap_changes(
    states: Sequence[str], feedback: Sequence[tuple[FeedbackKind, np.ndarray]]
) -> list[tuple[int, FeedbackKind]]:
    """``(i, kind)`` for each tick ``i >= 1`` where the state changes and a tap fires (the
    first declared feedback input's kind if several do), in tick order."""
    rows = fired_rows(states, feedback)
    if not rows or len(states) < 2:
        return []
    fired_any = np.logical_or.reduce(rows)
    changed = np.array([states[i] != states[i - 1] for i in range(1, len(states))], dtype=bool)
    out: list[tuple[int, FeedbackKind]] = []
    for i in (np.flatnonzero(changed & fired_any[1:]) + 1).tolist():
        kind = next(feedback[k][0] for k, row in enumerate(rows) if row[i])
        out.append((i, kind))
    return out


def credit_correction(
    state_names: Sequence[str],
    states: Sequence[str],
    feedback: Sequence[tuple[FeedbackKind, np.ndarray]],
    delays: np.ndarray,
) -> np.ndarray:
    """The soft desired trace: per tick, the probability of each state, shape ``(T, S)``.

    Args:
        state_names: the sketch's states (the columns), ``S`` of them.
        states: the recorded state per tick, length ``T``.
        feedback: ``(kind, fired)`` per feedback input in declaration order,
            ``fired`` of shape ``(T,)`` (as for ``implicit_correction``).
        delays: the delay distribution over ``0 .. D`` ticks, shape ``(D + 1,)``.

    Raises:
        LengthMismatchError: a feedback row of another length.
        UsageError: a state not in ``state_names``, or delays that are not a
            distribution.
    """
    p = np.asarray(delays, dtype=np.float64)
    if p.ndim != 1 or not p.size or not np.all(np.isfinite(p)) or np.any(p < 0) or not p.sum() > 0:
        raise UsageError("the delay distribution must be non-negative with positive mass")
    column = {s: k for k, s in enumerate(state_names)}
    try:
        codes = np.array([column[s] for s in states], dtype=np.int64)
    except KeyError as e:
        raise UsageError(f"state \"{e.args[0]}\" is not one of {', '.join(state_names)}") from None
    n_ticks = len(states)
    soft = np.zeros((n_ticks, len(state_names)))
    soft[np.arange(n_ticks), codes] = 1.0
    for i, kind in _tap_changes(states, feedback):
        b = np.zeros(len(state_names))
        b[codes[i]] = 1.0
        start = _run_start(states, i)
        if kind == "back":
            soft[start:i] = b
            continue
        # Next: tick i - j is b iff d >= j, with d conditioned on d <= i - start.
        reach = min(i - start, len(p) - 1)
        cond = p[: reach + 1]
        if not cond.sum() > 0:
            # The run is shorter than any delay: they wanted b before it began.
            soft[start:i] = b
            continue
        cond = cond / cond.sum()
        survival = 1.0 - np.cumsum(cond)[:-1]  # P(d >= j), j = 1 .. reach
        for j, s in enumerate(survival.tolist(), start=1):
            soft[i - j] = s * b + (1.0 - s) * soft[i - j]
    return soft


SOFT_CHUNK = 2048
"""Distinct traces scored against a soft trace at once (a few MB of temporaries)."""


def expected_overlap(run: GridRun, soft: np.ndarray) -> np.ndarray:
    """Every grid point's expected overlap with a soft desired trace, shape ``(N,)``.

    ``soft`` has shape ``(T, S)`` (:func:`credit_correction`); the score of a
    point whose trace is ``c`` is ``(1/T) sum_t soft[t, c_t]``, the paper's
    overlap marginalised over the taps' delays.

    Raises:
        LengthMismatchError: ``soft`` has another number of ticks or states.
    """
    n_keys, n_ticks = run.states.shape
    if soft.shape != (n_ticks, len(run.program.states)):
        raise LengthMismatchError(
            f"the soft target has shape {soft.shape}, the run {n_ticks} ticks and "
            f"{len(run.program.states)} states"
        )
    if not n_ticks:
        return np.ones(len(run.inverse))
    per_key = np.zeros(n_keys)
    for lo in range(0, n_keys, SOFT_CHUNK):  # bounded temporaries
        block = run.states[lo : lo + SOFT_CHUNK]
        for s in range(soft.shape[1]):  # a matrix-vector product per state: no gather
            per_key[lo : lo + SOFT_CHUNK] += (block == s) @ soft[:, s]
    return per_key[run.inverse] / n_ticks


def expected_overlap_of_states(
    state_names: Sequence[str], trace: Sequence[str], soft: np.ndarray
) -> float:
    """One trace's expected overlap with a soft desired trace (the scalar path).

    Raises:
        LengthMismatchError: ``trace`` and ``soft`` differ in length.
    """
    if soft.shape != (len(trace), len(state_names)):
        raise LengthMismatchError(
            f"the soft target has shape {soft.shape}, the trace {len(trace)} ticks"
        )
    if not trace:
        return 1.0
    column = {s: k for k, s in enumerate(state_names)}
    codes = np.array([column[s] for s in trace], dtype=np.int64)
    return float(soft[np.arange(len(trace)), codes].sum() / len(trace))


def observed_delays(
    states: Sequence[str],
    feedback: Sequence[tuple[FeedbackKind, np.ndarray]],
    repaired: Sequence[str],
    max_ticks: int,
) -> list[int]:
    """Each Next tap's delay as the repaired program explains it, in ticks.

    For a Next tap at tick ``i`` moving the recorded state to ``b``, the delay
    is ``i - tau``, where ``tau`` is the repaired trace's last entry into ``b``
    within the recorded run before the tap and at most ``max_ticks`` back (at
    ``i`` itself: delay 0). A tap the repaired program does not explain (it
    does not enter ``b`` there) gives no observation.

    Raises:
        LengthMismatchError: the traces or a feedback row differ in length.
    """
    if len(repaired) != len(states):
        raise LengthMismatchError(
            f"the repaired trace has {len(repaired)} ticks, the recorded one {len(states)}"
        )
    out = []
    for i, kind in _tap_changes(states, feedback):
        if kind != "next":
            continue
        b = states[i]
        lo = max(_run_start(states, i), i - max_ticks)
        for tau in range(i, lo - 1, -1):
            if repaired[tau] == b and (tau == 0 or repaired[tau - 1] != b):
                out.append(i - tau)
                break
    return out


def delay_path(posterior_path: str | os.PathLike[str]) -> str:
    """Where the delay prior of a posterior file lives: beside it, ``FILE.delays.json``."""
    return os.fspath(posterior_path) + ".delays.json"


def save_delay_prior(path: str | os.PathLike[str], prior: DelayPrior) -> None:
    """Write a delay prior as JSON, atomically (temp file, fsync, ``os.replace``)."""
    write_json_atomic(path, {
        "format": DELAY_FORMAT,
        "version": DELAY_VERSION,
        "tick_ms": prior.tick_ms,
        "taps": prior.taps,
        "counts": [float(c) for c in prior.counts],
    })


def load_delay_prior(path: str | os.PathLike[str], tick_ms: float | None = None) -> DelayPrior:
    """Read a delay prior written by :func:`save_delay_prior`.

    Args:
        path: the file (see :func:`delay_path`).
        tick_ms: if given, the sketch's tick, which the file's must equal.

    Raises:
        SortsketchError: no such file, not JSON, another format or version,
            bad counts, or another tick; one line naming the file.
    """
    name = os.fspath(path)
    if not os.path.lexists(name):
        raise SortsketchError(f"{name}: no such delay file")
    data = read_input_bytes(name, "delay file", MAX_DELAY_FILE_BYTES)
    try:
        doc = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as e:
        raise SortsketchError(f"{name}: not a delay file (invalid JSON: {e})") from None
    if not isinstance(doc, dict) or doc.get("format") != DELAY_FORMAT:
        raise SortsketchError(f"{name}: not a delay file (no \"format\": \"{DELAY_FORMAT}\")")
    if doc.get("version") != DELAY_VERSION:
        raise SortsketchError(
            f"{name}: delay file version {doc.get('version')!r}, this sortsketch reads "
            f"{DELAY_VERSION}"
        )
    tick, taps, counts = doc.get("tick_ms"), doc.get("taps"), doc.get("counts")
    if isinstance(tick, bool) or not isinstance(tick, int | float) or not (
        math.isfinite(tick) and tick > 0
    ):
        raise SortsketchError(f"{name}: \"tick_ms\" must be a positive number")
    if isinstance(taps, bool) or not isinstance(taps, int) or taps < 0:
        raise SortsketchError(f"{name}: \"taps\" must be a whole number >= 0")
    limit = math.floor(MAX_DELAY_MS / tick + 0.5) + 1
    if (
        not isinstance(counts, list) or not 1 <= len(counts) <= limit
        or not all(isinstance(c, int | float) and not isinstance(c, bool) for c in counts)
        or not all(math.isfinite(c) and c >= 0 for c in counts) or not sum(counts) > 0
    ):
        raise SortsketchError(
            f"{name}: \"counts\" must be 1 to {limit} finite numbers >= 0, not all 0"
        )
    if tick_ms is not None and float(tick) != float(tick_ms):
        raise SortsketchError(
            f"{name}: delays counted in ticks of {tick:g} ms, the sketch ticks every "
            f"{tick_ms:g} ms"
        )
    return DelayPrior(float(tick), np.array(counts, dtype=np.float64), taps)
