"""Interactions on virtual time, their replay, and the repair loop of the paper's Fig. 1.

- :func:`interact` runs one interaction of a sketch with the simulated user,
  recording it, on a virtual clock advanced tick by tick as fast as the CPU
  allows (the same ``main`` and drivers a live run uses, minus the hardware).
- :func:`replay` runs a recording's inputs back through ``main`` and returns
  the state trace and outputs per tick.
- :class:`RealtimeInteraction` runs one on real time instead: an asyncio
  loop and its scheduler, the face page served so that a person can watch and
  tap (their taps merge with the simulated user's), until the user is done or
  a duration cap.
- :func:`repair_loop` is the loop: interact, derive the corrected trace from
  the taps (implicit correction), Bayes-repair with the previous posterior as
  prior (:mod:`sortsketch.repair.pipeline`), save the posterior atomically,
  interact again with the repaired holes.
"""

from __future__ import annotations

import asyncio
import math
import os
import warnings
from collections.abc import Callable, Collection, Iterator, Mapping
from dataclasses import dataclass, field
from datetime import datetime, timedelta
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from reactivex.scheduler import HistoricalScheduler
from reactivex.scheduler.eventloop import AsyncIOScheduler

from sortsketch.drivers.record import (
    check_recording_dir,
    free_path,
    make_record_driver,
    recording_header,
)
from sortsketch.drivers.replay import make_replay_driver
from sortsketch.drivers.simulated_user import SimulatedUserSource, make_simulated_user_driver
from sortsketch.drivers.touchscreen import TouchscreenSource, make_touchscreen_driver
from sortsketch.engine.interpreter import Value
from sortsketch.language import Program
from sortsketch.repair import RepairError
from sortsketch.repair.corrections import DEFAULT_WINDOW_MS, overlap
from sortsketch.repair.pipeline import (
    engine_for,
    holes_from_posterior,
    initial_posterior,
    load_evidence,
    load_prior,
    repair,
)
from sortsketch.repair.posterior import save_posterior
from sortsketch.runtime.main import TickOutput, make_main
from sortsketch.runtime.run import Driver, make_time_driver, run
from sortsketch.simulation.scenario import Scenario
from sortsketch.traces.recording import Recording

VIRTUAL_EPOCH = datetime(2020, 7, 12)


@dataclass
class Interaction:
    """One recorded interaction with the simulated user."""

    path: Path | None
    states: list[str]
    truth: list[str]
    taps: int
    n_ticks: int


class Interact(Protocol):
    """One interaction of the loop: :func:`interact` or a :class:`RealtimeInteraction`."""

    def __call__(
        self,
        program: Program,
        holes: Mapping[str, Value],
        seed: int,
        record_path: Path | None,
        *,
        header_extra: Mapping[str, Any] | None = None,
    ) -> Interaction: ...


def max_ticks_of(max_ms: float | None, tick_ms: float) -> float:
    """The number of ticks a cap of ``max_ms`` allows (at least one; ``inf`` for no cap)."""
    if max_ms is None:
        return math.inf
    if not max_ms > 0:
        raise ValueError(f"max_ms must be > 0, got {max_ms}")
    return max(1, math.ceil(max_ms / tick_ms - 1e-9))


def _interaction_drivers(
    program: Program,
    holes: Mapping[str, Value],
    seed: int,
    record_path: Path | None,
    header_extra: Mapping[str, Any],
    scheduler: Any,
    scenario: Scenario | None = None,
) -> dict[str, Driver]:
    """The clock, the simulated user (``scenario``'s person, else the bundled sketch's)
    and (with a path) the record driver of one interaction."""
    drivers: dict[str, Driver] = {
        "time": make_time_driver(scheduler),
        "user": make_simulated_user_driver(
            program.name, seed, program.tick_ms, program=program, scenario=scenario
        ),
    }
    if record_path is not None:
        extra = dict(header_extra)
        if scenario is not None:
            extra.setdefault("scenario", Path(scenario.path).name)
        header = recording_header(program, holes, user="sim", seed=seed, **extra)
        drivers["record"] = make_record_driver(record_path, header)
    return drivers


def _probed(program: Program, holes: Mapping[str, Value],
            on_tick: Callable[[TickOutput], None]) -> Callable[[dict[str, Any]], Any]:
    """``make_main(program, holes)`` with ``on_tick`` subscribed to its ``ticks`` sink."""
    main = make_main(program, holes)

    def with_probe(sources: dict[str, Any]) -> dict[str, Any]:
        sinks = main(sources)
        sinks["ticks"].subscribe(on_tick)
        return sinks

    return with_probe


def interact(
    program: Program,
    holes: Mapping[str, Value],
    seed: int,
    record_path: Path | None,
    *,
    extra_drivers: Mapping[str, Driver] | None = None,
    header_extra: Mapping[str, Any] | None = None,
    max_ms: float | None = None,
    scenario: Scenario | None = None,
) -> Interaction:
    """Run ``program`` with the simulated user (``scenario``'s person; by default the
    bundled sketch's bundled one) until they are done (or ``max_ms``), on virtual time."""
    scheduler = HistoricalScheduler(VIRTUAL_EPOCH)
    bound = program.bind(holes)
    max_ticks = max_ticks_of(max_ms, program.tick_ms)
    drivers = _interaction_drivers(
        program, bound, seed, record_path, header_extra or {}, scheduler, scenario
    )
    drivers.update(extra_drivers or {})
    states: list[str] = []
    running = run(_probed(program, bound, lambda r: states.append(r.state)), drivers)
    user: SimulatedUserSource = running.sources["user"]
    step = timedelta(milliseconds=program.tick_ms)
    try:
        while not user.done and len(states) < max_ticks:
            scheduler.advance_by(step)
    finally:
        running.dispose()
    return Interaction(record_path, states, user.user.truth(), user.user.taps, len(states))


class OnItsOwnLoop:
    """An :class:`Interact` whose interaction is a coroutine, :meth:`interact`: each
    call runs it to its end on a fresh asyncio loop (blocking for as long as it takes
    in real time), so the loop can call it like :func:`interact`."""

    async def interact(
        self,
        program: Program,
        holes: Mapping[str, Value],
        seed: int,
        record_path: Path | None,
        *,
        header_extra: Mapping[str, Any] | None = None,
    ) -> Interaction:
        raise NotImplementedError

    def __call__(
        self,
        program: Program,
        holes: Mapping[str, Value],
        seed: int,
        record_path: Path | None,
        *,
        header_extra: Mapping[str, Any] | None = None,
    ) -> Interaction:
        return asyncio.run(
            self.interact(program, holes, seed, record_path, header_extra=header_extra)
        )


@dataclass
class RealtimeInteraction(OnItsOwnLoop):
    """Interactions on real time with the face page served, as an :class:`Interact`.

    Each call runs one interaction on a fresh asyncio loop: the
    :class:`~reactivex.scheduler.eventloop.AsyncIOScheduler` is the run's clock,
    the simulated user plays the user, and the touchscreen page is served on
    ``host:port`` for the length of the interaction, so a person can watch and
    tap (their taps reach the program as the simulated user's do). The port
    and the access token found by the first call are kept, so a page left open
    reconnects by itself to the next interaction after the repair in between.

    Attributes:
        host, port: where to serve the face page (port 0: a free port, once).
        allow_remote: serve beyond loopback (then a token is required).
        token: the page's access token (generated by the driver when remote).
        max_ms: cap on each interaction's length (``None``: until the user is done).
        on_start: called with the page's URL once it is served.
    """

    host: str = "127.0.0.1"
    port: int = 8080
    allow_remote: bool = False
    token: str | None = None
    max_ms: float | None = None
    on_start: Callable[[str], None] | None = None
    scenario: Scenario | None = None

    async def interact(
        self,
        program: Program,
        holes: Mapping[str, Value],
        seed: int,
        record_path: Path | None,
        *,
        header_extra: Mapping[str, Any] | None = None,
    ) -> Interaction:
        """The interaction on the running loop: serve, run until done or the cap, stop."""
        scheduler = AsyncIOScheduler(asyncio.get_running_loop())
        bound = program.bind(holes)
        max_ticks = max_ticks_of(self.max_ms, program.tick_ms)
        taps = [n for n, k in program.inputs.items() if k == "event" and n.endswith("Tapped")]
        drivers = _interaction_drivers(
            program, bound, seed, record_path, {"clock": "real", **(header_extra or {})},
            scheduler, self.scenario,
        )
        drivers["screen"] = make_touchscreen_driver(
            taps, self.host, self.port, allow_remote=self.allow_remote, token=self.token
        )
        states: list[str] = []
        over = asyncio.Event()
        user: SimulatedUserSource | None = None

        def on_tick(r: TickOutput) -> None:
            states.append(r.state)
            if len(states) >= max_ticks or (user is not None and user.done):
                over.set()

        running = run(_probed(program, bound, on_tick), drivers)
        user = running.sources["user"]
        screen: TouchscreenSource = running.sources["screen"]
        served = False
        try:
            await screen.start()  # SortsketchError if the port is taken
            served = True
            self.port, self.token = screen.port, screen.token
            if self.on_start is not None:
                self.on_start(screen.url)
            await over.wait()
        finally:
            running.dispose()
            await screen.stop()
            if not served and record_path is not None:
                record_path.unlink(missing_ok=True)  # no interaction: leave no stub file
        return Interaction(record_path, states, user.user.truth(), user.user.taps, len(states))


DONE_LABEL = "Done"
"""The button ``session --user robot`` adds to the face page: the person ends the interaction."""


@dataclass
class RobotInteraction(OnItsOwnLoop):
    """Interactions on the robot, as an :class:`Interact`: the paper's loop on hardware.

    Each call runs one interaction on a fresh asyncio loop with the real drivers
    (camera, microphone, speech, the arm with ``arm``, and the touchscreen page
    on ``host:port``), recording it. It ends when the robot has been in one of
    ``final`` (default: the sketch's last state) for ``final_ms``, after
    ``max_ms``, or when the person taps the **Done** button the page shows next
    to the sketch's own buttons. The person's taps on the sketch's buttons are
    in the recording, so the repair loop derives the corrected trace from them.
    The port and token found by the first call are kept, so an open page
    reconnects to the next interaction by itself.

    There is no simulated person, so :attr:`Interaction.truth` is empty.
    """

    camera: str = "0"
    mic: str | None = None
    arm: str | None = None
    host: str = "127.0.0.1"
    port: int = 8080
    allow_remote: bool = False
    token: str | None = None
    max_ms: float | None = None
    final: tuple[str, ...] | None = None
    final_ms: float = 2000.0
    on_start: Callable[[str], None] | None = None

    def check(self) -> None:
        """Check the flags now (a bad value is a :class:`UsageError`), opening nothing."""
        from sortsketch.runtime.robot import robot_drivers

        robot_drivers(self.camera, self.mic, self.arm, HistoricalScheduler(VIRTUAL_EPOCH))
        make_touchscreen_driver([], self.host, self.port, allow_remote=self.allow_remote,
                                token=self.token)

    async def interact(
        self,
        program: Program,
        holes: Mapping[str, Value],
        seed: int,
        record_path: Path | None,
        *,
        header_extra: Mapping[str, Any] | None = None,
    ) -> Interaction:
        """The interaction on the running loop: open the devices, serve, run, close."""
        from reactivex import operators as ops

        from sortsketch.drivers.touchscreen import tap_input
        from sortsketch.runtime.robot import robot_drivers

        scheduler = AsyncIOScheduler(asyncio.get_running_loop())
        bound = program.bind(holes)
        final = set(self.final or (program.states[-1],))
        unknown = sorted(final - set(program.states))
        if unknown:
            from sortsketch.errors import UsageError

            raise UsageError(f"final state '{unknown[0]}' is not a state of {program.name}")
        max_ticks = max_ticks_of(self.max_ms, program.tick_ms)
        final_ticks = max(1, math.ceil(self.final_ms / program.tick_ms - 1e-9))
        taps = [n for n, k in program.inputs.items() if k == "event" and n.endswith("Tapped")]
        done_input = tap_input(DONE_LABEL)
        drivers: dict[str, Driver] = dict(robot_drivers(self.camera, self.mic, self.arm, scheduler))
        drivers["screen"] = make_touchscreen_driver(
            [*taps, done_input], self.host, self.port, allow_remote=self.allow_remote,
            token=self.token,
        )
        if record_path is not None:
            header = recording_header(program, bound, user="robot", seed=seed, clock="real",
                                      **(header_extra or {}))
            drivers["record"] = make_record_driver(record_path, header)
        drivers["time"] = make_time_driver(scheduler)  # after the devices: tick 0 once open
        states: list[str] = []
        over = asyncio.Event()
        tapped = [0]

        def on_tick(r: TickOutput) -> None:
            states.append(r.state)
            in_final = 0
            for state in reversed(states):
                if state not in final or in_final >= final_ticks:
                    break
                in_final += 1
            if len(states) >= max_ticks or in_final >= final_ticks:
                over.set()

        probed = _probed(program, bound, on_tick)

        def with_done(screen: dict[str, Any]) -> dict[str, Any]:
            return {**screen, "buttons": [*screen["buttons"], DONE_LABEL]}

        def with_done_button(sources: dict[str, Any]) -> dict[str, Any]:
            sinks = probed(sources)
            sinks["screen"] = sinks["screen"].pipe(ops.map(with_done))
            return sinks

        running = run(with_done_button, drivers)
        screen: TouchscreenSource = running.sources["screen"]
        streams = screen.streams()
        subscriptions = [streams[done_input].subscribe(lambda _: over.set())]
        subscriptions += [streams[name].subscribe(lambda _: tapped.__setitem__(0, tapped[0] + 1))
                          for name in taps if name in streams]
        served = False
        try:
            await screen.start()  # SortsketchError if the port is taken
            served = True
            self.port, self.token = screen.port, screen.token
            if self.on_start is not None:
                self.on_start(screen.url)
            await over.wait()
        finally:
            for subscription in subscriptions:
                subscription.dispose()
            running.dispose()
            await screen.stop()
            if not served and record_path is not None:
                record_path.unlink(missing_ok=True)  # no interaction: leave no stub file
        return Interaction(record_path, states, [], tapped[0], len(states))


@dataclass
class Replayed:
    """A recording run back through ``main``: states and outputs per tick."""

    states: list[str]
    outputs: list[tuple[int, str, Value]]
    n_ticks: int


def replay(
    program: Program,
    recording: str | os.PathLike[str] | Recording,
    holes: Mapping[str, Value],
    without: Collection[str] = (),
) -> Replayed:
    """Replay the recorded inputs through ``make_main(program, holes)`` on virtual time.

    The replay runs as many ticks as the recording spans: up to its end record
    if it has one (quiet last ticks included), else up to its last record's tick.

    ``holes`` run as they are, in their hole's range and grid or not (see
    :meth:`Program.admitting`; a recording's header is bound with
    :meth:`Program.bind_recorded`); an unknown name or a value of the wrong
    type is a :class:`UsageError`.

    Raises:
        SortsketchError: bad holes (as above, or a temporal operator's duration
            the engines refuse, located in the sketch), or a missing or
            malformed recording.
    """
    program = program.admitting(holes)
    scheduler = HistoricalScheduler(VIRTUAL_EPOCH)
    replay_driver = make_replay_driver(
        recording, program.inputs, scheduler, program.tick_ms, without
    )
    main = make_main(program, holes)
    states: list[str] = []
    outputs: list[tuple[int, str, Value]] = []

    def probe(r: TickOutput) -> None:
        if r.t >= 0:
            states.append(r.state)
        outputs.extend((r.t, name, value) for name, value in r.outputs)

    def with_probe(sources: dict[str, Any]) -> dict[str, Any]:
        sinks = main(sources)
        sinks["user"].subscribe(probe)
        return sinks

    running = run(with_probe, {"time": make_time_driver(scheduler), "replay": replay_driver})
    n_ticks = running.sources["replay"].n_ticks
    try:
        scheduler.advance_to(VIRTUAL_EPOCH + timedelta(milliseconds=n_ticks * program.tick_ms))
    finally:
        running.dispose()
    return Replayed(states[:n_ticks], [o for o in outputs if o[0] < n_ticks], n_ticks)


def recorded_outputs(
    program: Program, recording: Any, n_ticks: int
) -> list[tuple[int, str, Value]]:
    """The outputs a recording holds, as ``(tick, name, value)`` (``-1`` for ``init``)."""
    found: list[tuple[int, str, Value]] = []
    for record in recording.records:
        if record.stream in program.outputs:
            tick = -1 if record.t == 0 else int(record.t // program.tick_ms)
            if tick < n_ticks:
                found.append((tick, record.stream, record.value))
    return found


@dataclass
class Iteration:
    """One turn of the loop; overlaps are against the corrected trace of this turn.

    ``overlap_before`` is the paper's: the trace the old holes give on the
    interaction's inputs without the taps (not the recorded trace, which the
    taps already steered), against the corrected trace.
    """

    index: int
    recording: Path | None
    holes: dict[str, Value]
    taps: int
    n_ticks: int
    overlap_before: float
    overlap_after: float
    truth_overlap: float
    repaired: dict[str, Value] = field(default_factory=dict)
    verdict: str = "repaired"


def repair_loop(
    program: Program,
    iterations: int,
    seed: int,
    record_dir: str | os.PathLike[str],
    posterior_path: str | os.PathLike[str] | None = None,
    interaction: Interact = interact,
    window_ms: float = DEFAULT_WINDOW_MS,
    holes_path: str | os.PathLike[str] | None = None,
) -> Iterator[Iteration]:
    """The paper's Fig. 1 loop, one :class:`Iteration` per interaction, lazily.

    ``interaction`` runs each interaction: :func:`interact` (virtual time, the
    default) or a :class:`RealtimeInteraction`; ``window_ms`` is the implicit
    correction's window (how late a "Next" tap comes after the missed change).
    Each repair goes through :func:`sortsketch.repair.pipeline.repair`: an
    interaction without complaints changes nothing, and the posterior (when
    ``posterior_path`` is given) is saved after every repair that changed it,
    and the repaired holes to ``holes_path`` (``{"holes": ...}``, atomically)
    if given, as a behaviour folder keeps them. Without a simulated person (the
    robot) there is no user's wish: ``truth_overlap`` is NaN.
    """
    directory = check_recording_dir(record_dir)
    engine = engine_for(program)
    if posterior_path is not None and Path(posterior_path).exists():
        posterior = load_prior(program, posterior_path)
        holes = holes_from_posterior(program, posterior)
    else:
        posterior = initial_posterior(program)
        holes = program.initial_holes()
    for k in range(iterations):
        path = free_path(directory, f"{program.name}-session-seed{seed}-iter{k + 1}")
        run_seed = seed * 1000 + k
        done = interaction(program, holes, run_seed, path, header_extra={"iteration": k + 1})
        evidence = load_evidence(program, path, window_ms=window_ms)
        try:
            outcome = repair(
                program, [evidence.example], method="bayes", current=holes, prior=posterior,
                engine=engine, history={"recording": path.name, "taps": done.taps},
            )
        except RepairError as e:  # no hole setting explains the feedback: keep going as is
            warnings.warn(f"{path.name}: {e}", stacklevel=1)
            yield Iteration(
                k + 1, path, dict(holes), done.taps, evidence.example.n_ticks, math.nan,
                math.nan, math.nan, dict(holes), "unexplained",
            )
            continue
        assert outcome.posterior is not None
        if outcome.verdict != "nothing to repair":
            if posterior_path is not None:
                save_posterior(posterior_path, outcome.posterior)
            if holes_path is not None:
                from sortsketch.behaviour.folder import write_holes

                write_holes(holes_path, outcome.holes)
        posterior = outcome.posterior
        states = evidence.recorded
        truth = done.truth[: len(states)]
        wish = overlap(states[: len(truth)], truth) if truth else math.nan
        yield Iteration(
            k + 1, path, dict(holes), done.taps, evidence.example.n_ticks,
            outcome.overlap_before[0], float(np.round(outcome.overlap_after[0], 6)),
            wish, dict(outcome.holes), outcome.verdict,
        )
        holes = outcome.holes
