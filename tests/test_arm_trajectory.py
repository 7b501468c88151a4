"""Gesture trajectories on virtual time: exact commands at exact ticks, limits, velocity."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest
from reactivex.testing import ReactiveTest, TestScheduler
from reactivex.testing.recorded import Recorded

from sortsketch.drivers.arm_trajectory import (
    GESTURES,
    JointState,
    Keyframe,
    TrajectoryPlanner,
    gesture_commands,
    peak_speed,
    quintic,
)

IDS = (11, 12, 13, 14, 15)


def on_next(time: float, value: str) -> Recorded[Any]:
    """A hot-observable record at a float virtual time (seconds)."""
    return ReactiveTest.on_next(time, value)  # type: ignore[arg-type]


def min_jerk(p0: float, p1: float, s: float) -> float:
    """Scalar reference: the minimum-jerk blend from p0 to p1 at phase s in [0, 1]."""
    return p0 + (p1 - p0) * (10 * s**3 - 15 * s**4 + 6 * s**5)


def planner(
    max_velocity: float = 10.0,
    limit: float = 0.6,
    gestures: Mapping[str, tuple[Keyframe, ...]] = GESTURES,
) -> TrajectoryPlanner:
    return TrajectoryPlanner((-limit,) * 5, (limit,) * 5, max_velocity, 50, gestures)


@dataclass(frozen=True)
class Command:
    """One emitted command: virtual time and ``{servo_id: radians}``."""

    time: float
    pose: dict[int, float]


def commands(messages: list[Any]) -> list[Command]:
    """The on_next records of a TestScheduler observer, as plain values."""
    return [Command(m.time, m.value.value) for m in messages if m.value.kind == "N"]


def run(
    events: list[Recorded[Any]], plan: TrajectoryPlanner, initial: tuple[float, ...] = (0.0,) * 5
) -> list[Command]:
    scheduler = TestScheduler()
    gestures = scheduler.create_hot_observable(*events)
    observer = scheduler.start(
        lambda: gesture_commands(gestures, plan, initial, IDS, scheduler=scheduler), disposed=1000.0
    )
    return commands(observer.messages)


def test_rest_from_an_offset_pose_follows_min_jerk_at_exact_ticks() -> None:
    # rest: one keyframe of 0.8 s -> 40 ticks of 20 ms; velocity limit not binding.
    # tick | time   | yaw
    #    1 | 300.02 | min_jerk(0.5, 0, 1/40)
    #   20 | 300.40 | 0.25 (half way)
    #   40 | 300.80 | 0.0 exactly, then nothing more
    start = (0.5, -0.2, 0.1, 0.3, 0.0)
    messages = run([on_next(300.0, "rest")], planner(), start)
    assert len(messages) == 40
    for k, message in enumerate(messages, start=1):
        assert message.time == pytest.approx(300.0 + k * 0.02, abs=1e-9)
        s = k / 40
        expected = {i: min_jerk(p, 0.0, s) for i, p in zip(IDS, start, strict=True)}
        assert message.pose == pytest.approx(expected, abs=1e-12)
    assert messages[19].pose[11] == pytest.approx(0.25, abs=1e-12)
    assert messages[-1].pose == {i: 0.0 for i in IDS}


def test_nod_hits_each_keyframe_on_its_tick() -> None:
    # nod keyframes of 0.3, 0.3, 0.3, 0.4 s -> ticks 15, 30, 45, 65; wrist is servo 14.
    messages = run([on_next(250.0, "nod")], planner())
    wrist = [m.pose[14] for m in messages]
    assert len(messages) == 65
    assert (wrist[14], wrist[29], wrist[44], wrist[64]) == (0.35, -0.1, 0.35, 0.0)


def test_velocity_limit_stretches_the_segment() -> None:
    # shake's first keyframe: yaw 0 -> 0.4 in 0.3 s nominal; at 0.5 rad/s the
    # min-jerk peak 1.875 * 0.4 / T needs T >= 1.5 s = 75 ticks.
    messages = run([on_next(250.0, "shake")], planner(max_velocity=0.5))
    yaw = [m.pose[11] for m in messages]
    assert yaw[74] == 0.4
    assert yaw[73] < 0.4


def velocities(messages: list[Command]) -> list[float]:
    """Largest joint speed between consecutive commands, rad/s."""
    speeds = []
    for before, after in zip(messages, messages[1:], strict=False):
        dt = after.time - before.time
        step = max(abs(after.pose[i] - before.pose[i]) for i in IDS)
        speeds.append(step / dt)
    return speeds


@pytest.mark.parametrize("max_velocity", [0.3, 1.0, 2.5])
def test_preempting_gestures_never_exceed_the_velocity_limit(max_velocity: float) -> None:
    events = [
        on_next(201.0, "shake"),
        on_next(201.37, "nod"),  # between ticks, mid-swing
        on_next(202.0, "tilt_left"),
        on_next(202.01, "tilt_right"),
        on_next(203.5, "shake"),
        on_next(204.0, "rest"),
    ]
    messages = run(events, planner(max_velocity=max_velocity))
    assert max(velocities(messages)) <= max_velocity * (1 + 1e-9)
    assert messages[-1].pose == {i: 0.0 for i in IDS}


def test_preemption_starts_from_the_commanded_pose_and_velocity() -> None:
    plan = planner(max_velocity=1.0)
    messages = run([on_next(201.0, "shake"), on_next(201.5, "rest")], plan)
    before = [m for m in messages if m.time <= 201.5 + 1e-9]
    after = [m for m in messages if m.time > 201.5 + 1e-9]

    # The first command after the switch continues the motion at about the
    # same speed (C1), instead of stopping. (The gesture at 201.5 pre-empts
    # the tick due at the same instant, so the gap is 40 ms.)
    def speed(a: Command, b: Command) -> float:
        return (b.pose[11] - a.pose[11]) / (b.time - a.time)

    assert speed(before[-2], before[-1]) > 0.5
    assert speed(before[-1], after[0]) == pytest.approx(speed(before[-2], before[-1]), rel=0.15)
    assert after[0].time == pytest.approx(201.52, abs=1e-9)


def test_targets_outside_the_limits_are_clamped_never_sent() -> None:
    wide: Mapping[str, tuple[Keyframe, ...]] = {
        "reach": (Keyframe((2.0, -2.0, 0.0, 0.0, 0.0), 0.5),)
    }
    messages = run([on_next(210.0, "reach")], planner(limit=0.3, gestures=wide))
    values = [v for m in messages for v in m.pose.values()]
    assert max(values) == 0.3
    assert min(values) == -0.3
    assert messages[-1].pose[11] == 0.3


def test_a_start_outside_the_limits_is_clamped_in_every_command() -> None:
    messages = run([on_next(210.0, "rest")], planner(limit=0.2), (0.5,) * 5)
    assert all(abs(v) <= 0.2 for m in messages for v in m.pose.values())


def test_unknown_gestures_are_ignored_and_reported() -> None:
    scheduler = TestScheduler()
    unknown: list[str] = []
    gestures = scheduler.create_hot_observable(
        on_next(210.0, "dance"), on_next(211.0, "nod"), on_next(211.5, "moonwalk")
    )
    observer = scheduler.start(
        lambda: gesture_commands(
            gestures, planner(), (0.0,) * 5, IDS, scheduler=scheduler, on_unknown=unknown.append
        )
    )
    assert unknown == ["dance", "moonwalk"]
    emitted = commands(observer.messages)
    assert emitted[0].time == pytest.approx(211.02)
    assert len(emitted) == 65


def test_completion_waits_for_the_running_gesture() -> None:
    scheduler = TestScheduler()
    gestures = scheduler.create_hot_observable(
        on_next(210.0, "rest"),
        ReactiveTest.on_completed(210.1),  # type: ignore[arg-type]
    )
    observer = scheduler.start(
        lambda: gesture_commands(gestures, planner(), (0.1,) * 5, IDS, scheduler=scheduler)
    )
    last: Any = observer.messages[-1]
    assert last.value.kind == "C"
    assert last.time == pytest.approx(210.8)
    assert len(commands(observer.messages)) == 40


def test_peak_speed_of_min_jerk_is_1_875_distance_over_duration() -> None:
    c = quintic(np.array([0.0]), np.array([0.0]), np.array([0.6]), 2.0)
    assert peak_speed(c, 2.0) == pytest.approx(1.875 * 0.6 / 2.0)


def test_quintic_matches_boundary_conditions_with_initial_velocity() -> None:
    c = quintic(np.array([0.1]), np.array([0.7]), np.array([-0.2]), 0.8)[0]
    position = np.polynomial.polynomial.Polynomial(c)
    velocity = position.deriv()
    assert (position(0.0), velocity(0.0)) == pytest.approx((0.1, 0.7))
    assert (position(0.8), velocity(0.8), velocity.deriv()(0.8)) == pytest.approx(
        (-0.2, 0.0, 0.0), abs=1e-12
    )


def test_planned_segments_are_whole_ticks_and_within_speed() -> None:
    plan = planner(max_velocity=0.8)
    start = JointState(np.array([0.3, 0.0, 0.0, -0.2, 0.0]), np.array([0.7, 0, 0, -0.5, 0]))
    trajectory = plan.plan("shake", start)
    assert trajectory is not None
    for segment in trajectory.segments:
        assert peak_speed(segment.coefficients, segment.ticks / 50) <= 0.8 * (1 + 1e-9)
    assert trajectory.ticks == sum(s.ticks for s in trajectory.segments)
    assert math.isclose(trajectory.state(trajectory.ticks / 50).position[0], 0.0, abs_tol=1e-12)
