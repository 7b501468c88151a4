"""``run``, ``replay`` and ``session``: a sketch live (simulated user, robot or ROS), a
recording replayed, the Fig. 1 repair loop.

:func:`register` adds them to the CLI's sub-parsers; each ``cmd_*`` returns the exit
status and raises :class:`~sortsketch.errors.SortsketchError` for bad input (the CLI
prints it in one line, exit 2).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import math
import sys
from datetime import datetime
from pathlib import Path
from typing import Any

from sortsketch.cli.flags import (
    COUNT,
    SECONDS,
    SEED,
    add_robust_flags,
    add_set_flag,
    add_window_flag,
    add_without_flag,
    fmt_value,
    parse_sets,
    screen_address,
)
from sortsketch.errors import SortsketchError, UsageError
from sortsketch.language import Program, load

__all__ = [
    "add_person_flags",
    "cmd_replay",
    "cmd_run",
    "cmd_session",
    "register",
    "session_interaction",
]

DEFAULT_RECORD_DIR = "recordings"


def _record_path(program: Program, directory: str, label: str) -> Path:
    from sortsketch.drivers.record import check_recording_dir, free_path

    return free_path(check_recording_dir(directory), f"{program.name}-{label}")


def _ros_mapping(args: argparse.Namespace, program: Program) -> Any:
    """The ``--ros`` mapping file, read and checked against ``program`` before anything
    opens (:func:`~sortsketch.drivers.ros2.load_mapping`), and ``ROS_DOMAIN_ID``; None
    without ``--ros``."""
    if getattr(args, "ros", None) is None:
        return None
    import os

    from sortsketch.drivers.ros2 import check_domain_id, load_mapping

    mapping = load_mapping(args.ros, program)
    check_domain_id(os.environ.get("ROS_DOMAIN_ID"))
    return mapping


def _robot_drivers(args: argparse.Namespace, scheduler: Any) -> dict[str, Any]:
    """The robot's device drivers from ``--camera``, ``--mic`` and ``--arm``, checked now,
    in the order they are opened (:mod:`sortsketch.session.robot`)."""
    from sortsketch.session.robot import robot_drivers

    return robot_drivers(args.camera, args.mic, args.arm, scheduler)


def cmd_run(args: argparse.Namespace) -> int:
    """Run a sketch with the simulated user (default) or the robot's sensors.

    Returns 0 when the run ends (its duration, the simulated user is done, or with
    ``--user robot`` the person taps the face page's **Done**) and 130 when Ctrl-C
    stopped it; either way every driver was disposed (recording closed, camera
    released, arm torque off). A device that cannot be opened raises a
    :class:`SortsketchError` after the ones already opened were closed.
    """
    from reactivex.scheduler.eventloop import AsyncIOScheduler

    from sortsketch.behaviour.folder import resolve
    from sortsketch.drivers.record import make_record_driver, recording_header
    from sortsketch.drivers.simulated_user import make_simulated_user_driver
    from sortsketch.drivers.touchscreen import make_touchscreen_driver

    # SKETCH may be a behaviour folder; the simulated person is its scenario (or --scenario)
    person = args.user if getattr(args, "ros", None) is None else "robot"
    resolved = resolve(
        args.sketch, user=person, scenario=args.scenario, holes=args.holes,
        posterior=args.posterior, record=args.record, default_record_dir=DEFAULT_RECORD_DIR,
    )
    program, holes = resolved.program, resolved.holes
    if args.duration is not None and not args.duration > 0:
        raise UsageError(f"--duration must be > 0 seconds, got {args.duration}")
    if args.fast and args.user == "robot":
        raise UsageError("--fast needs the simulated user (a robot runs in real time)")
    if args.fast and args.ros is not None:
        raise UsageError("--fast needs the simulated user (ROS runs in real time)")
    mapping = _ros_mapping(args, program)
    # with --ros the person is reached through the robot's topics: no simulated user
    user = "ros" if mapping is not None and args.user == "sim" else args.user
    drivers: dict[str, Any] = {}
    if user == "sim":
        drivers["user"] = make_simulated_user_driver(
            program.name, args.seed, program.tick_ms, program=program, scenario=resolved.scenario
        )
    path = None
    if resolved.record_dir != "off":
        path = _record_path(program, resolved.record_dir, f"{user}-seed{args.seed}")
        header = recording_header(
            program, holes, user=user, seed=args.seed, started=datetime.now().isoformat()
        )
        drivers["record"] = make_record_driver(path, header)
    taps = [n for n, k in program.inputs.items() if k == "event" and n.endswith("Tapped")]
    if args.fast:
        from sortsketch.session.interactions import interact

        del drivers["user"]
        max_ms = None if args.duration is None else args.duration * 1000
        result = interact(program, holes, args.seed, None, extra_drivers=drivers, max_ms=max_ms,
                          scenario=resolved.scenario)
        print(f"{result.n_ticks} ticks, {result.taps} taps" + (f"; recorded {path}" if path else ""))
        return 0
    if args.user == "robot":  # the person ends the run with the page's Done button
        from sortsketch.drivers.touchscreen import tap_input
        from sortsketch.session.interactions import DONE_LABEL

        taps.append(tap_input(DONE_LABEL))
    host, port = screen_address(args.screen)
    drivers["screen"] = make_touchscreen_driver(
        taps, host, port, allow_remote=args.allow_remote
    )
    status = 0
    # asyncio.Runner rather than asyncio.run: the devices' drivers are made (and their
    # flags checked) on the loop's scheduler before anything is opened.
    with asyncio.Runner() as runner:
        scheduler = AsyncIOScheduler(runner.get_loop())
        if mapping is not None:
            from sortsketch.drivers.ros2 import make_ros_driver

            # the node before the recording: one that cannot open leaves no file
            post = runner.get_loop().call_soon_threadsafe
            drivers = {"ros": make_ros_driver(mapping, scheduler, post), **drivers}
        if args.user == "robot":
            # devices first: one that cannot be opened stops the start before the
            # recording file exists, and they are disposed last, after the recording
            drivers = {**_robot_drivers(args, scheduler), **drivers}
        try:
            runner.run(_run_live(program, holes, drivers, scheduler, args))
        except KeyboardInterrupt:
            print("interrupted", file=sys.stderr)
            status = 130
    if path is not None and path.exists():
        print(f"recorded {path}")
    return status


async def _run_live(
    program: Program,
    holes: dict[str, Any],
    drivers: dict[str, Any],
    scheduler: Any,
    args: argparse.Namespace,
) -> None:
    """Open the drivers in order (``run`` rolls back those opened if one fails), serve the
    face page, tick until the duration, the simulated user ends or (``--user robot``) the
    person taps Done, then dispose them all."""
    from sortsketch.drivers.touchscreen import tap_input
    from sortsketch.runtime.main import make_main
    from sortsketch.runtime.run import make_time_driver, run
    from sortsketch.session.interactions import DONE_LABEL, with_done_button

    main = make_main(program, holes)
    if "ros" in drivers:
        from sortsketch.session.ros import with_ros_sink

        main = with_ros_sink(main)  # the ROS driver publishes from every tick's result
    robot = args.user == "robot"
    if robot:
        main = with_done_button(main)
    # the time driver after the devices: tick 0 starts once they are open
    running = run(main, {**drivers, "time": make_time_driver(scheduler)})
    screen = running.sources["screen"]
    finished = asyncio.Event()
    done = (screen.streams()[tap_input(DONE_LABEL)].subscribe(lambda _: finished.set())
            if robot else None)
    try:
        await screen.start()
        print(f"face page: {screen.url}", flush=True)
        user = running.sources.get("user")
        allowed = math.inf if args.duration is None else args.duration * 1000 / program.tick_ms

        def check(ticks: int | None) -> int:
            """Once per tick, on the run's scheduler: stop at the duration or when the user is."""
            ticks = (ticks or 0) + 1
            if ticks >= allowed or (user is not None and user.done):
                finished.set()
            return ticks

        periodic = scheduler.schedule_periodic(program.tick_ms / 1000, check, 0)
        try:
            await finished.wait()
        finally:
            periodic.dispose()
    finally:
        if done is not None:
            done.dispose()
        try:
            running.dispose()
        finally:
            with contextlib.suppress(Exception):
                await screen.stop()


def _replay_program(args: argparse.Namespace, recording: Any) -> Program:
    """SKETCH if given (a path or bundled name from the user), else the sketch the
    header names: a bare name, never a path (:func:`load_program_name`)."""
    from sortsketch.sketches import load_program_name

    if args.sketch:
        return load(args.sketch)
    name = recording.header.get("program")
    if name is None:
        raise UsageError(f"{args.recording}: the header names no program; give SKETCH")
    try:
        return load_program_name(name, Path(args.recording).parent)
    except SortsketchError as e:
        if "error:" in str(e).split("\n", 1)[0]:
            raise  # the sketch's own errors, located in its file
        raise SortsketchError(f"{args.recording}: {e}; or give SKETCH") from None


def _recorded_holes(program: Program, recording: Any, path: str) -> dict[str, Any]:
    """The holes the recording ran with (:meth:`Program.bind_recorded`: values outside
    a hole's range or grid are kept as they are); the initial ones if it names none."""
    recorded = recording.header.get("holes")
    if recorded is None:
        return program.initial_holes()
    if not isinstance(recorded, dict):
        raise SortsketchError(f"{path}: the header's holes must be a JSON object")
    try:
        return program.bind_recorded(recorded)
    except SortsketchError as e:
        raise SortsketchError(f"{path}: header: {e}") from None


def _check_recorded_states(program: Program, recording: Any) -> None:
    """Every recorded state is one of the sketch's (else a located one-line error)."""
    from sortsketch.errors import TraceFormatError
    from sortsketch.traces.sampling import STATE_STREAM

    data = recording.stream(STATE_STREAM)
    for value, line in zip(data.values, data.lines, strict=True):
        if isinstance(value, str) and value and value not in program.states:
            shown = value if len(value) <= 40 else value[:37] + "..."
            known = ", ".join(program.states)
            raise TraceFormatError(
                recording.path, int(line),
                f"recorded state {shown!r} is not a state of {program.name} ({known})",
            )


def _tick_of(t_ms: float, stream: str, program: Program) -> int:
    """The tick a recorded output or state belongs to (``-1``: ``init``, at time 0)."""
    return -1 if t_ms == 0 and stream in program.outputs else int(t_ms // program.tick_ms)


def _last_tick_records(
    program: Program, recording: Any, last: int, streams: set[str]
) -> list[tuple[str, Any]]:
    """The recorded outputs and state changes of tick ``last`` (with ``init``'s when it
    is tick 0), in file order."""
    ticks = {last, -1} if last == 0 else {last}
    return [
        (r.stream, r.value) for r in recording.records
        if r.stream in streams and _tick_of(r.t, r.stream, program) in ticks
    ]


def _replayed_last_tick(result: Any, last: int, outputs: bool) -> list[tuple[str, Any]]:
    """What the record driver writes for tick ``last`` of the replay (with ``init``'s when
    it is tick 0): its outputs (if ``outputs``), then the state if it changed."""
    ticks = {last, -1} if last == 0 else {last}
    found = [(name, value) for t, name, value in result.outputs if t in ticks] if outputs else []
    previous = result.states[last - 1] if last > 0 else None
    if result.states[last] != previous:
        found.append(("state", result.states[last]))
    return found


def cmd_replay(args: argparse.Namespace) -> int:
    """Replay a recording with its own holes (``--set`` overrides only what it names);
    exit 0 if it reproduces exactly, 1 if not.

    States are compared tick by tick, and outputs too when the recording holds
    any of the sketch's outputs (an imported JS recording holds the authors'
    own output streams instead: its states alone are compared, and it says so).
    A recording with an end record (a run that ended cleanly) is compared in
    full, its last tick included. Without one (a run killed, an older file) the
    last tick is compared as far as the recording goes: a run killed while
    writing the records of its last tick (its inputs, outputs, then the state)
    leaves some of them out, so the recorded ones must be the first of the
    replayed ones.
    """
    from sortsketch.repair.corrections import overlap
    from sortsketch.session.replay import recorded_outputs, replay
    from sortsketch.traces import read_recording
    from sortsketch.traces.sampling import STATE_STREAM, sample_states

    recording = read_recording(args.recording)
    program = _replay_program(args, recording)
    holes = {**_recorded_holes(program, recording, args.recording),
             **parse_sets(program, args.sets)}
    _check_recorded_states(program, recording)
    result = replay(program, recording, holes, args.without)
    n = result.n_ticks
    states = sample_states(recording, n, program.tick_ms)
    if n == 0 and recording.end is not None:
        raise SortsketchError(f"{args.recording}: its end record says no tick ran: "
                              "nothing to replay")
    if n == 0:
        raise SortsketchError(f"{args.recording}: a header and no records: nothing to replay")
    if states is None and n > 1:
        raise SortsketchError(f"{args.recording}: no state stream to compare with")
    if states is None:  # cut before its first tick's state: that tick is the last
        states = result.states[:1]
    # outputs are compared unless the recording holds none of them while the replay
    # emits some (an imported JS recording keeps the authors' own output streams)
    has_outputs = not result.outputs or any(
        name in recording.stream_names for name in program.outputs
    )
    streams = {STATE_STREAM, *(program.outputs if has_outputs else ())}
    # every tick but the last in full; the last in full too if the file has its end
    # record, else as far as the file goes (a killed run may cut it short)
    last = n - 1
    diff = [t for t in range(last) if states[t] != result.states[t]]
    outputs = [o for o in recorded_outputs(program, recording, n) if o[0] < last and last > 0]
    replayed_outputs = [o for o in result.outputs if o[0] < last and last > 0]
    outputs_agree = not has_outputs or outputs == replayed_outputs
    recorded_tail = _last_tick_records(program, recording, last, streams)
    replayed_tail = _replayed_last_tick(result, last, has_outputs)
    whole = recording.end is not None
    tail_agrees = recorded_tail == replayed_tail[: None if whole else len(recorded_tail)]
    cut = not whole and tail_agrees and len(recorded_tail) < len(replayed_tail)
    if recording.header.get("sketch_hash") not in (None, program.content_hash):
        print("note: the sketch changed since this recording was made")
    if program.holes and not recording.header.get("holes"):
        print("note: the header records no holes; replayed with the sketch's initial ones")
    compared = result.states if not cut else result.states[:last]
    print(f"{n} ticks; overlap with the recorded states "
          f"{overlap(states[: len(compared)], compared):.3f}")
    if not diff and outputs_agree and tail_agrees:
        what = "the recording" if has_outputs else "the recorded states"
        notes = []
        if not has_outputs:
            notes.append("the recording holds none of the sketch's outputs "
                         f"({', '.join(program.outputs) or 'none'}) to compare")
        if cut:
            notes.append(f"its last tick, {last}, is cut short: compared as far as it goes")
        print(f"reproduces {what} exactly" + (f" ({'; '.join(notes)})" if notes else ""))
        return 0
    if diff:
        t = diff[0]
        print(f"first differing tick: {t} ({t * program.tick_ms / 1000:g} s): "
              f"recorded {states[t]}, replayed {result.states[t]}")
    elif not outputs_agree:
        first = next(
            (i for i, (a, b) in enumerate(zip(outputs, replayed_outputs, strict=False))
             if a != b),
            min(len(outputs), len(replayed_outputs)),
        )
        recorded = outputs[first] if first < len(outputs) else None
        replayed = replayed_outputs[first] if first < len(replayed_outputs) else None
        print(f"states agree; outputs differ from output {first + 1}: "
              f"recorded {_output_text(recorded)}, replayed {_output_text(replayed)}")
    else:
        shown = ", ".join(_record_text(r) for r in recorded_tail) or "nothing"
        again = ", ".join(_record_text(r) for r in replayed_tail) or "nothing"
        print(f"the last tick, {last} ({last * program.tick_ms / 1000:g} s), differs: "
              f"recorded {shown}; replayed {again}")
    return 1


def _record_text(record: tuple[str, Any]) -> str:
    """``say("Hi")`` or ``state "wait"`` for a record of a tick's end."""
    stream, value = record
    text = fmt_value(value)
    text = text if len(text) <= 40 else text[:37] + "..."
    return f"state {text}" if stream == "state" else f"{stream}({text})"


def _output_text(output: tuple[int, str, Any] | None) -> str:
    """``say("Hi") at tick 3`` for an output, ``nothing`` for none."""
    if output is None:
        return "nothing"
    tick, name, value = output
    text = fmt_value(value)
    text = text if len(text) <= 40 else text[:37] + "..."
    return f"{name}({text}) at " + ("init" if tick < 0 else f"tick {tick}")


def _session_interaction(args: argparse.Namespace, program: Program) -> Any:
    """The loop's interaction: virtual time (``--fast``, the default) or real time with
    the face page (``--realtime``); either capped by ``--duration`` seconds if given.
    With ``--ros``, the robot's topics and the face page, for ``--duration`` seconds."""
    from functools import partial

    from sortsketch.drivers.touchscreen import make_touchscreen_driver
    from sortsketch.session.interactions import RealtimeInteraction, interact

    max_ms = None if args.duration is None else args.duration * 1000
    if args.ros is not None and args.fast:
        raise UsageError("--fast needs the simulated user (ROS runs in real time)")
    if args.ros is not None and max_ms is None:
        raise UsageError("session --ros needs --duration S (the length of each interaction: "
                         "no simulated user ends it)")
    mapping = _ros_mapping(args, program)
    if not args.realtime and mapping is None:
        return partial(interact, max_ms=max_ms)
    host, port = screen_address(args.screen)
    make_touchscreen_driver([], host, port, allow_remote=args.allow_remote)  # checks now
    shown: list[str] = []

    def announce(url: str) -> None:
        if url not in shown:
            shown.append(url)
            print(f"face page: {url}", flush=True)

    if mapping is not None:
        from sortsketch.session.ros import RosInteraction

        assert max_ms is not None
        return RosInteraction(mapping, max_ms, (host, port, args.allow_remote), announce)
    return RealtimeInteraction(host, port, args.allow_remote, max_ms=max_ms, on_start=announce)


def cmd_session(args: argparse.Namespace) -> int:
    """The repair loop with the simulated user: interact, correct, repair, repeat."""
    from tqdm import tqdm

    from sortsketch.behaviour.folder import resolve
    from sortsketch.drivers.record import check_recording_dir
    from sortsketch.session.loop import repair_loop

    if args.ros is not None and args.user == "robot":
        raise UsageError("--ros and --user robot: give one (ROS topics, or the robot's drivers)")
    # SKETCH may be a behaviour folder: its scenario, recordings/, posterior and holes.json
    resolved = resolve(args.sketch, user="robot" if args.ros is not None else args.user,
                       scenario=args.scenario, record=args.record,
                       default_record_dir=DEFAULT_RECORD_DIR)
    program = resolved.program
    posterior = args.posterior or resolved.posterior
    check_recording_dir(resolved.record_dir)
    if args.ros is not None:
        interaction = _session_interaction(args, program)
    else:  # the simulated person (virtual or real time) or the robot's drivers
        interaction = session_interaction(args, resolved)
    loop = repair_loop(
        program, args.iterations, args.seed, resolved.record_dir, posterior, interaction,
        args.window_ms, holes_path=resolved.holes_path, forget=args.forget,
        feedback_error=args.feedback_error,
    )
    print("iter  taps  ticks  overlap-before  overlap-after  with-user-wish  repair", flush=True)
    bar = tqdm(loop, total=args.iterations, unit="interaction", file=sys.stderr, leave=False)
    done = 0
    try:
        for it in bar:
            done += 1
            wish = "-" if math.isnan(it.truth_overlap) else f"{it.truth_overlap:.3f}"
            tqdm.write(f"{it.index:>4}  {it.taps:>4}  {it.n_ticks:>5}  {it.overlap_before:>14.3f}"
                       f"  {it.overlap_after:>13.3f}  {wish:>14}  {it.verdict}",
                       file=sys.stdout)
    except KeyboardInterrupt:
        bar.close()
        print(f"interrupted after {done} interaction(s)", file=sys.stderr)
        return 130
    holes = ", ".join(f"{k}={v}" for k, v in it.repaired.items())
    print(f"repaired holes: {holes}")
    if posterior:
        print(f"posterior saved to {posterior}" if Path(posterior).exists()
              else f"no posterior saved: nothing to repair in {done} interaction(s)")
    return 0


def add_person_flags(p: argparse.ArgumentParser, *, session: bool) -> None:
    """``--scenario`` for ``run`` and ``session``; for ``session`` also ``--user`` and the
    robot's devices (``run`` has its own)."""
    p.add_argument("--scenario", metavar="FILE.toml",
                   help="the simulated person (docs/scenarios.md); default: the behaviour "
                        "folder's scenario.toml, or a bundled task's own")
    if not session:
        return
    p.add_argument("--user", choices=("sim", "robot"), default="sim",
                   help="the simulated person (default) or the robot's real drivers")
    p.add_argument("--camera", default="0", metavar="SPEC",
                   help="with --user robot: device index, video file or URL")
    p.add_argument("--mic", default=None, metavar="SPEC",
                   help="with --user robot: device name/index or wav:PATH")
    p.add_argument("--arm", default=None, metavar="PORT",
                   help="with --user robot: serial port of the neck arm")
    p.add_argument("--final", action="append", default=None, metavar="STATE",
                   help="with --user robot: a state that ends an interaction (repeatable; "
                        "default: the sketch's last state)")


def session_interaction(args: argparse.Namespace, resolved: Any) -> Any:
    """The loop's interaction: the simulated person on virtual time (the default) or on
    real time with the face page (``--realtime``), or the robot (``--user robot``: real
    drivers, a Done button, the final state); each capped by ``--duration`` if given."""
    from functools import partial

    from sortsketch.session.interactions import RealtimeInteraction, RobotInteraction, interact

    max_ms = None if args.duration is None else args.duration * 1000
    shown: list[str] = []

    def announce(url: str) -> None:
        if url not in shown:
            shown.append(url)
            print(f"face page: {url}", flush=True)

    host, port = screen_address(args.screen)
    if args.user == "robot":
        if args.fast:
            raise UsageError("--fast needs the simulated user (a robot runs in real time)")
        final = tuple(args.final) if args.final else None
        for state in final or ():
            if state not in resolved.program.states:
                raise UsageError(f"--final {state}: not a state of {resolved.program.name} "
                                 f"({', '.join(resolved.program.states)})")
        robot = RobotInteraction(args.camera, args.mic, args.arm, host, port,
                                 args.allow_remote, max_ms=max_ms, final=final,
                                 on_start=announce)
        robot.check()
        return robot
    if not args.realtime:
        return partial(interact, max_ms=max_ms, scenario=resolved.scenario)
    from sortsketch.drivers.touchscreen import make_touchscreen_driver

    make_touchscreen_driver([], host, port, allow_remote=args.allow_remote)  # checks now
    return RealtimeInteraction(host, port, args.allow_remote, max_ms=max_ms,
                               on_start=announce, scenario=resolved.scenario)


def register(sub: Any) -> None:
    """Register ``run``, ``replay`` and ``session`` on the CLI's sub-parsers."""

    p = sub.add_parser("run", help="run a sketch on the robot or with the simulated user")
    p.add_argument("sketch", metavar="SKETCH", help="a sketch, a bundled name or a behaviour folder")
    p.add_argument("--user", choices=("sim", "robot"), default="sim")
    add_person_flags(p, session=False)
    p.add_argument("--camera", default="0", metavar="SPEC", help="device index, file or URL")
    p.add_argument("--mic", default=None, metavar="SPEC", help="device name/index or wav:PATH")
    p.add_argument("--arm", default=None, metavar="PORT", help="serial port of the neck arm")
    p.add_argument("--screen", default="127.0.0.1:8080", metavar="HOST:PORT")
    p.add_argument("--allow-remote", action="store_true",
                   help="serve the face page beyond loopback (prints an access token)")
    group = p.add_mutually_exclusive_group()
    group.add_argument("--holes", metavar="FILE")
    group.add_argument("--posterior", metavar="FILE")
    p.add_argument("--record", default=None, metavar="DIR",
                   help="recording folder ('off' for none; default: the behaviour folder's "
                        f"recordings/, else {DEFAULT_RECORD_DIR})")
    p.add_argument("--duration", type=SECONDS, default=None, metavar="S")
    p.add_argument("--seed", type=SEED, default=0)
    speed = p.add_mutually_exclusive_group()
    speed.add_argument("--realtime", action="store_true", help="real time (the default)")
    speed.add_argument("--fast", action="store_true", help="virtual time, no face page")
    p.add_argument("--ros", metavar="MAP.toml", default=None,
                   help="read inputs from and publish outputs to ROS 2 topics, as the mapping "
                        "file says (no simulated user; docs/ros2.md)")
    p.set_defaults(run=cmd_run)

    p = sub.add_parser("replay", help="replay a recording; does it reproduce?")
    p.add_argument("recording", metavar="RECORDING")
    p.add_argument("sketch", metavar="SKETCH", nargs="?")
    add_set_flag(p)
    add_without_flag(p)
    p.set_defaults(run=cmd_replay)

    p = sub.add_parser("session", help="interact, correct and repair, N times (paper Fig. 1)")
    p.add_argument("sketch", metavar="SKETCH", help="a sketch, a bundled name or a behaviour folder")
    add_person_flags(p, session=True)
    p.add_argument("--iterations", type=COUNT, default=5, metavar="N")
    p.add_argument("--seed", type=SEED, default=0)
    p.add_argument("--record", default=None, metavar="DIR",
                   help=f"default: the behaviour folder's recordings/, else {DEFAULT_RECORD_DIR}")
    p.add_argument("--posterior", metavar="FILE",
                   help="saved after every repair (default: the behaviour folder's)")
    add_window_flag(p)
    add_robust_flags(p)
    p.add_argument("--duration", type=SECONDS, default=None, metavar="S",
                   help="cap each interaction at S seconds (default: until the user is done)")
    speed = p.add_mutually_exclusive_group()
    speed.add_argument("--fast", action="store_true", help="virtual time (the default)")
    speed.add_argument("--realtime", action="store_true",
                       help="real time, serving the face page so a person can watch and tap")
    p.add_argument("--screen", default="127.0.0.1:8080", metavar="HOST:PORT",
                   help="where --realtime serves the face page (port 0: any free port)")
    p.add_argument("--allow-remote", action="store_true",
                   help="serve the face page beyond loopback (prints an access token)")
    p.add_argument("--ros", metavar="MAP.toml", default=None,
                   help="interact through ROS 2 topics, as the mapping file says, for "
                        "--duration seconds each (docs/ros2.md)")
    p.set_defaults(run=cmd_session)

