"""Gesture trajectories for the neck: pure planning and a scheduler-driven command stream.

A gesture (``"nod"``, ``"shake"``, ...) is a short list of joint-space
keyframes. The planner turns it into a :class:`Trajectory`: one quintic
segment per keyframe, each stretched so that no joint exceeds the maximum
velocity and so that every keyframe falls on a control tick. A new gesture
pre-empts the running one: its first segment starts from the current commanded
position *and velocity*, so the motion stays continuous (C1) instead of
stopping dead.

:func:`gesture_commands` plays trajectories on an injected reactivex
scheduler, emitting one clamped joint command per control tick, and is tested
on virtual time. Nothing here performs I/O or reads the clock.

Axes: every array is indexed by joint, ``(n_joints,)``, in the order of the
planner's ``ids`` (for the OpenMANIPULATOR-X: base yaw, shoulder, elbow, wrist
pitch, gripper).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import reactivex
from reactivex import Observable, abc
from reactivex.disposable import CompositeDisposable, SerialDisposable
from reactivex.scheduler import TimeoutScheduler

log = logging.getLogger(__name__)

YAW, SHOULDER, ELBOW, WRIST, GRIPPER = range(5)
N_JOINTS = 5


@dataclass(frozen=True)
class Keyframe:
    """A target pose (radians per joint, ``(n_joints,)``) reached after ``duration`` seconds.

    ``duration`` is nominal: the planner lengthens it when the velocity limit requires.
    """

    pose: tuple[float, ...]
    duration: float


def _pose(**joints: float) -> tuple[float, ...]:
    values = [0.0] * N_JOINTS
    for name, value in joints.items():
        values[{"yaw": YAW, "shoulder": SHOULDER, "elbow": ELBOW, "wrist": WRIST}[name]] = value
    return tuple(values)


#: The gesture library. The OpenMANIPULATOR-X has no roll joint, so a head
#: tilt is rendered as a turn of the base with the head pitched, which reads
#: as a cocked head from the front. Nod and shake end at rest; tilts hold.
GESTURES: Mapping[str, tuple[Keyframe, ...]] = {
    "rest": (Keyframe(_pose(), 0.8),),
    "nod": (
        Keyframe(_pose(wrist=0.35, elbow=0.1), 0.3),
        Keyframe(_pose(wrist=-0.1), 0.3),
        Keyframe(_pose(wrist=0.35, elbow=0.1), 0.3),
        Keyframe(_pose(), 0.4),
    ),
    "shake": (
        Keyframe(_pose(yaw=0.4), 0.3),
        Keyframe(_pose(yaw=-0.4), 0.5),
        Keyframe(_pose(yaw=0.4), 0.5),
        Keyframe(_pose(), 0.35),
    ),
    "tilt_left": (Keyframe(_pose(yaw=0.25, wrist=0.25, elbow=-0.1), 0.6),),
    "tilt_right": (Keyframe(_pose(yaw=-0.25, wrist=0.25, elbow=-0.1), 0.6),),
}


@dataclass(frozen=True)
class Segment:
    """A quintic from ``start`` over ``ticks`` control ticks: ``coefficients`` is ``(n_joints, 6)``.

    Position at local time ``t`` seconds is ``sum(c[:, k] * t**k)``.
    """

    start_tick: int
    ticks: int
    coefficients: np.ndarray
    target: np.ndarray


def quintic(p0: np.ndarray, v0: np.ndarray, p1: np.ndarray, duration: float) -> np.ndarray:
    """Coefficients ``(n_joints, 6)`` of the quintic from ``(p0, v0, a=0)`` to ``(p1, v=0, a=0)``.

    With ``v0 = 0`` this is the minimum-jerk profile ``p0 + (p1-p0)(10s^3 - 15s^4 + 6s^5)``.
    """
    t = duration
    delta = p1 - p0
    c = np.zeros((len(p0), 6))
    c[:, 0] = p0
    c[:, 1] = v0
    c[:, 3] = (20 * delta - 12 * v0 * t) / (2 * t**3)
    c[:, 4] = (-30 * delta + 16 * v0 * t) / (2 * t**4)
    c[:, 5] = (12 * delta - 6 * v0 * t) / (2 * t**5)
    return c


def peak_speed(coefficients: np.ndarray, duration: float) -> float:
    """The largest ``|velocity|`` of any joint over ``[0, duration]``, found exactly.

    Velocity is a quartic; its extremes are at the ends or at real roots of the
    acceleration (a cubic), so those are the only points evaluated.
    """
    best = 0.0
    powers = np.arange(6)
    for c in coefficients:
        velocity = c[1:] * powers[1:]
        acceleration = velocity[1:] * np.arange(1, 5)
        candidates = [0.0, duration]
        if np.any(acceleration[1:] != 0):
            roots = np.roots(acceleration[::-1])
            candidates += [r.real for r in roots if abs(r.imag) < 1e-12 and 0 < r.real < duration]
        for t in candidates:
            best = max(best, abs(float(np.polyval(velocity[::-1], t))))
    return best


@dataclass(frozen=True)
class JointState:
    """Commanded position and velocity of every joint, ``(n_joints,)`` each."""

    position: np.ndarray
    velocity: np.ndarray


@dataclass(frozen=True)
class Trajectory:
    """Consecutive segments on the control-tick grid, starting at tick 0."""

    segments: tuple[Segment, ...]
    control_hz: float

    @property
    def ticks(self) -> int:
        """Total length in control ticks."""
        last = self.segments[-1]
        return last.start_tick + last.ticks

    def state(self, t: float) -> JointState:
        """Position and velocity at ``t`` seconds after the start (held after the end)."""
        tick = t * self.control_hz
        segment = self.segments[-1]
        for candidate in self.segments:
            if tick < candidate.start_tick + candidate.ticks:
                segment = candidate
                break
        local = min(t - segment.start_tick / self.control_hz, segment.ticks / self.control_hz)
        local = max(local, 0.0)
        c = segment.coefficients
        powers = local ** np.arange(6)
        position = c @ powers
        velocity = c[:, 1:] @ (np.arange(1, 6) * local ** np.arange(5))
        return JointState(position, velocity)

    def at_tick(self, k: int) -> np.ndarray:
        """Position ``(n_joints,)`` at control tick ``k``; exactly the keyframe at segment ends."""
        for segment in self.segments:
            if k < segment.start_tick + segment.ticks:
                local = (k - segment.start_tick) / self.control_hz
                return segment.coefficients @ (local ** np.arange(6))
        return self.segments[-1].target

    @property
    def final(self) -> np.ndarray:
        """The pose at the end of the trajectory."""
        return self.at_tick(self.ticks)


@dataclass(frozen=True)
class TrajectoryPlanner:
    """Plans velocity-limited gesture trajectories within joint limits.

    Args:
        lower: lower joint limits, radians ``(n_joints,)``.
        upper: upper joint limits, radians ``(n_joints,)``.
        max_velocity: largest joint speed, rad/s.
        control_hz: command rate; segment durations are whole numbers of ticks.
        gestures: the gesture library (defaults to :data:`GESTURES`).
    """

    lower: tuple[float, ...]
    upper: tuple[float, ...]
    max_velocity: float
    control_hz: float
    gestures: Mapping[str, tuple[Keyframe, ...]] = field(default_factory=lambda: GESTURES)

    def clamp(self, position: np.ndarray) -> np.ndarray:
        """``position`` projected into the joint limits (never widens a step)."""
        return np.clip(position, np.asarray(self.lower), np.asarray(self.upper))

    def plan(self, gesture: str, start: JointState) -> Trajectory | None:
        """The trajectory of ``gesture`` from ``start``, or None for an unknown gesture."""
        keyframes = self.gestures.get(gesture)
        if keyframes is None:
            return None
        segments = []
        position, velocity = start.position, start.velocity
        tick = 0
        for keyframe in keyframes:
            target = self.clamp(np.asarray(keyframe.pose, dtype=float))
            coefficients, ticks = self._segment(position, velocity, target, keyframe.duration)
            segments.append(Segment(tick, ticks, coefficients, target))
            tick += ticks
            position, velocity = target, np.zeros_like(target)
        return Trajectory(tuple(segments), self.control_hz)

    def _segment(
        self, p0: np.ndarray, v0: np.ndarray, p1: np.ndarray, nominal: float
    ) -> tuple[np.ndarray, int]:
        """The shortest whole-tick quintic no faster than the limit and no shorter than nominal."""
        distance = float(np.max(np.abs(p1 - p0)))
        # 1.875 is the peak of the minimum-jerk velocity profile (in units of distance/duration).
        duration = max(nominal, 1.875 * distance / self.max_velocity, 1.0 / self.control_hz)
        ticks = math.ceil(duration * self.control_hz - 1e-9)
        for _ in range(100):
            coefficients = quintic(p0, v0, p1, ticks / self.control_hz)
            if peak_speed(coefficients, ticks / self.control_hz) <= self.max_velocity * (1 + 1e-9):
                return coefficients, ticks
            ticks = math.ceil(ticks * 1.25)
        raise ArithmeticError("no duration satisfies the velocity limit")


class _GesturePlayer:
    """One subscription of :func:`gesture_commands`: the gesture playing and its next tick.

    Between gestures the arm rests at the last commanded pose; a new gesture
    starts from the pose and velocity commanded at its arrival.
    """

    def __init__(
        self,
        observer: abc.ObserverBase[dict[int, float]],
        planner: TrajectoryPlanner,
        initial: Sequence[float],
        servo_ids: tuple[int, ...],
        scheduler: abc.SchedulerBase,
        on_unknown: Callable[[str], None] | None,
    ) -> None:
        """Store the subscription's observer and configuration; nothing is scheduled yet."""
        self._observer = observer
        self._planner = planner
        self._servo_ids = servo_ids
        self._scheduler = scheduler
        self._on_unknown = on_unknown
        self.ticking = SerialDisposable()  # the next command, disposed with the subscription
        self._trajectory: Trajectory | None = None
        self._t0 = 0.0
        self._rest = JointState(np.asarray(initial, dtype=float), np.zeros(len(servo_ids)))
        self._completed = False

    def _now(self) -> float:
        """The scheduler's time in seconds."""
        return self._scheduler.to_seconds(self._scheduler.now)

    def _commanded_state(self, t: float) -> JointState:
        """The pose and velocity commanded at time ``t`` (s)."""
        if self._trajectory is None:
            return self._rest
        return self._trajectory.state(t - self._t0)

    def _schedule_tick(self, trajectory: Trajectory, t0: float, k: int) -> None:
        """Emit tick ``k`` of ``trajectory`` at ``t0 + k / control_hz``, then the next one."""

        def action(_: abc.SchedulerBase, __: Any = None) -> None:
            position = self._planner.clamp(trajectory.at_tick(k))
            self._observer.on_next(dict(zip(self._servo_ids, map(float, position), strict=True)))
            if k < trajectory.ticks:
                self._schedule_tick(trajectory, t0, k + 1)
            else:
                self._trajectory = None
                self._rest = JointState(position, np.zeros(len(self._servo_ids)))
                if self._completed:
                    self._observer.on_completed()

        self.ticking.disposable = self._scheduler.schedule_absolute(
            t0 + k / self._planner.control_hz, action
        )

    def on_gesture(self, name: str) -> None:
        """Pre-empt the running trajectory with gesture ``name`` (an unknown one is ignored)."""
        t0 = self._now()
        state = self._commanded_state(t0)
        start = JointState(self._planner.clamp(state.position), state.velocity)
        trajectory = self._planner.plan(name, start)
        if trajectory is None:
            log.warning("arm: unknown gesture %r ignored", name)
            if self._on_unknown is not None:
                self._on_unknown(name)
            return
        self._trajectory = trajectory
        self._t0 = t0
        self._schedule_tick(trajectory, t0, 1)

    def on_completed(self) -> None:
        """Complete once the running gesture (if any) has finished."""
        self._completed = True
        if self._trajectory is None:
            self._observer.on_completed()


def gesture_commands(
    gestures: Observable[str],
    planner: TrajectoryPlanner,
    initial: Sequence[float],
    ids: Sequence[int],
    scheduler: abc.SchedulerBase | None = None,
    on_unknown: Callable[[str], None] | None = None,
) -> Observable[dict[int, float]]:
    """Joint commands ``{servo_id: radians}`` at the control rate while a gesture plays.

    On each gesture at virtual time ``t0`` the running trajectory (if any) is
    pre-empted from its commanded state at ``t0``; commands follow at
    ``t0 + k / control_hz`` for ``k = 1 .. ticks`` and stop when the gesture
    ends. Every command is clamped into the joint limits. Unknown gesture
    names are logged, passed to ``on_unknown`` and otherwise ignored.

    Args:
        gestures: gesture names.
        planner: the trajectory planner (limits, velocity, rate).
        initial: commanded pose before the first gesture, ``(n_joints,)``.
        ids: servo ID of each joint, the keys of the emitted dicts.
        scheduler: where ticks are scheduled; defaults to the subscription's
            scheduler, then :class:`TimeoutScheduler`.
        on_unknown: called with each unknown gesture name.
    """
    servo_ids = tuple(ids)

    def subscribe(
        observer: abc.ObserverBase[dict[int, float]], scheduler_: abc.SchedulerBase | None = None
    ) -> abc.DisposableBase:
        player = _GesturePlayer(
            observer,
            planner,
            initial,
            servo_ids,
            scheduler or scheduler_ or TimeoutScheduler.singleton(),
            on_unknown,
        )
        subscription = gestures.subscribe(
            player.on_gesture, observer.on_error, player.on_completed, scheduler=scheduler_
        )
        return CompositeDisposable(subscription, player.ticking)

    return reactivex.create(subscribe)
