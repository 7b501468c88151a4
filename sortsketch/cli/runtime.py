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
from typing import TYPE_CHECKING, Any

from sortsketch.cli.behaviour import load_sketch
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
from sortsketch.language import Program

if TYPE_CHECKING:
    from sortsketch.session.interactions import Interact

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
    from sortsketch.behaviour.folder import resolve
    from sortsketch.drivers.record import make_record_driver, recording_header
    from sortsketch.drivers.simulated_user import make_simulated_user_driver

    # SKETCH may be a behaviour folder; the simulated person is its scenario (or --scenario)
    person = args.user if getattr(args, "ros", None) is None else "robot"
    resolved = resolve(
        args.sketch, user=person, scenario=args.scenario, holes=args.holes,
        posterior=args.posterior, record=args.record, default_record_dir=DEFAULT_RECORD_DIR,
    )
    program, holes = resolved.program, resolved.holes
    _check_run_flags(args)
    mapping = _ros_mapping(args, program)
    # with --ros the person is reached through the robot's topics: no simulated user
    user = "ros" if mapping is not None and args.user == "sim" else args.user
    drivers: dict[str, Any] = {}
    if user == "sim" and not args.fast:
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
    if args.fast:
        from sortsketch.session.interactions import interact

        max_ms = None if args.duration is None else args.duration * 1000
        result = interact(program, holes, args.seed, None, extra_drivers=drivers, max_ms=max_ms,
                          scenario=resolved.scenario)
        print(f"{result.n_ticks} ticks, {result.taps} taps" + (f"; recorded {path}" if path else ""))
        return 0
    status = _run_on_a_loop(program, holes, drivers, mapping, args)
    if path is not None and path.exists():
        print(f"recorded {path}")
    return status


def _check_run_flags(args: argparse.Namespace) -> None:
    """``run``'s flags that only make sense together, checked before anything opens."""
    if args.duration is not None and not args.duration > 0:
        raise UsageError(f"--duration must be > 0 seconds, got {args.duration}")
    if args.fast and args.user == "robot":
        raise UsageError("--fast needs the simulated user (a robot runs in real time)")
    if args.fast and args.ros is not None:
        raise UsageError("--fast needs the simulated user (ROS runs in real time)")


def _run_on_a_loop(
    program: Program,
    holes: dict[str, Any],
    drivers: dict[str, Any],
    mapping: Any,
    args: argparse.Namespace,
) -> int:
    """Run in real time on an asyncio loop with the face page (and the ROS node, the robot's
    devices) added to ``drivers``; 0 when the run ends, 130 on Ctrl-C."""
    from reactivex.scheduler.eventloop import AsyncIOScheduler

    from sortsketch.drivers.touchscreen import make_touchscreen_driver, tap_input, tap_inputs

    taps = tap_inputs(program)
    if args.user == "robot":  # the person ends the run with the page's Done button
        from sortsketch.session.interactions import DONE_LABEL

        taps.append(tap_input(DONE_LABEL))
    host, port = screen_address(args.screen)
    drivers["screen"] = make_touchscreen_driver(
        taps, host, port, allow_remote=args.allow_remote
    )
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
            return 130
    return 0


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
        return load_sketch(args.sketch)
    name = recording.header.get("program")
    if name is None:
        raise UsageError(f"{args.recording}: the header names no program; give SKETCH")
    try:
        return load_program_name(name, Path(args.recording).parent)
    except SortsketchError as e:
        if "error:" in str(e).split("\n", 1)[0]:
            raise  # the sketch's own errors, located in its file
        raise SortsketchError(f"{args.recording}: {e}; or give SKETCH") from None


def cmd_replay(args: argparse.Namespace) -> int:
    """Replay a recording with its own holes (``--set`` overrides only what it names);
    exit 0 if it reproduces exactly, 1 if not (how they are compared:
    :func:`sortsketch.session.replay.compare`). An imported JS recording holds the
    authors' own output streams instead of the sketch's: its states alone are compared,
    and the verdict says so.
    """
    from sortsketch.session.replay import check_recorded_states, compare, recorded_holes, replay
    from sortsketch.traces import read_recording

    recording = read_recording(args.recording)
    program = _replay_program(args, recording)
    holes = {**recorded_holes(program, recording, args.recording),
             **parse_sets(program, args.sets)}
    check_recorded_states(program, recording)
    result = replay(program, recording, holes, args.without)
    c = compare(program, recording, result, args.recording)
    if recording.header.get("sketch_hash") not in (None, program.content_hash):
        print("note: the sketch changed since this recording was made")
    if program.holes and not recording.header.get("holes"):
        print("note: the header records no holes; replayed with the sketch's initial ones")
    print(f"{c.n_ticks} ticks; overlap with the recorded states {c.overlap:.3f}")
    last = c.n_ticks - 1
    if c.reproduces:
        what = "the recording" if c.has_outputs else "the recorded states"
        notes = []
        if not c.has_outputs:
            notes.append("the recording holds none of the sketch's outputs "
                         f"({', '.join(program.outputs) or 'none'}) to compare")
        if c.cut:
            notes.append(f"its last tick, {last}, is cut short: compared as far as it goes")
        print(f"reproduces {what} exactly" + (f" ({'; '.join(notes)})" if notes else ""))
        return 0
    if c.first_differing_tick is not None:
        t = c.first_differing_tick
        print(f"first differing tick: {t} ({t * program.tick_ms / 1000:g} s): "
              f"recorded {c.recorded_states[t]}, replayed {c.replayed_states[t]}")
    elif c.output_difference is not None:
        first, recorded, replayed = c.output_difference
        print(f"states agree; outputs differ from output {first + 1}: "
              f"recorded {_output_text(recorded)}, replayed {_output_text(replayed)}")
    else:
        shown = ", ".join(_record_text(r) for r in c.recorded_tail) or "nothing"
        again = ", ".join(_record_text(r) for r in c.replayed_tail) or "nothing"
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
    interaction = session_interaction(args, resolved)
    loop = repair_loop(
        program, args.iterations, args.seed, resolved.record_dir, posterior, interaction,
        args.window_ms, holes_path=resolved.holes_path, forget=args.forget,
        feedback_error=args.feedback_error, decision=args.decision, sharpness=args.sharpness,
    )
    print("iter  taps  ticks  overlap-before  overlap-after  with-user-wish  repair", flush=True)
    bar = tqdm(loop, total=args.iterations, unit="interaction", file=sys.stderr, leave=False,
               disable=not sys.stderr.isatty())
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


def session_interaction(args: argparse.Namespace, resolved: Any) -> Interact:
    """The loop's interaction: the simulated person on virtual time (the default) or on
    real time with the face page (``--realtime``), the robot (``--user robot``: real
    drivers, a Done button, the final state), or a ROS 2 robot (``--ros``: its topics and
    the face page); each capped by ``--duration`` if given (``--ros`` needs it: no
    simulated user ends its interactions). Every flag is checked now, nothing opened."""
    from functools import partial

    from sortsketch.session.interactions import RealtimeInteraction, RobotInteraction, interact

    max_ms = None if args.duration is None else args.duration * 1000
    mapping = None
    if args.ros is not None:
        if args.fast:
            raise UsageError("--fast needs the simulated user (ROS runs in real time)")
        if max_ms is None:
            raise UsageError("session --ros needs --duration S (the length of each "
                             "interaction: no simulated user ends it)")
        mapping = _ros_mapping(args, resolved.program)
    shown: list[str] = []

    def announce(url: str) -> None:
        if url not in shown:
            shown.append(url)
            print(f"face page: {url}", flush=True)

    host, port = screen_address(args.screen)
    if mapping is not None:
        from sortsketch.session.ros import RosInteraction

        assert max_ms is not None
        ros = RosInteraction(mapping, max_ms, page=True, host=host, port=port,
                             allow_remote=args.allow_remote, on_start=announce)
        ros.check()
        return ros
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
    realtime = RealtimeInteraction(host, port, args.allow_remote, max_ms=max_ms,
                                   on_start=announce, scenario=resolved.scenario)
    realtime.check()
    return realtime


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

