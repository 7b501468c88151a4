"""Benchmark of the ROS 2 bridge: publish -> output latency, and CPU at 10 Hz with 6 inputs.

The app (this process) runs a 100 ms-tick sketch with six number inputs on ROS 2
(:func:`sortsketch.session.ros.run_on_ros`); the scripted fake robot (a second process,
:mod:`sortsketch.drivers.ros2_fake_robot`) publishes all six at 10 Hz and, every 237 ms
(never aligned with the ticks), a new value on ``trigger``; the sketch echoes each new
trigger value on the tick that samples it, and the fake robot hears the echo.

- **latency**: from the fake robot's publish of trigger value k to its receipt of
  ``echo(k)``, both on the fake robot's clock. A value waits for the end of its tick
  (uniform in 0..100 ms), so the target is one tick + 20 ms (120 ms) at most.
- **CPU**: user+system CPU time over the measured window divided by its wall time
  (% of one core), for this whole process (the bridge, the tick sampler, the
  interpreter; no recording, no face page) and for the driver's spin thread alone
  (rclpy and DDS receiving, reading the fields, handing them to the loop), from
  ``/proc/self/task/TID/stat``.

Usage: ``python benchmarks/ros_latency.py [--triggers N] [--out FILE.json]``. Sets a
localhost discovery range and a domain id of its own unless given in the environment.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import resource
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

TICK_MS = 100
TRIGGER_EVERY_MS = 237
OTHERS = ("a1", "a2", "a3", "a4", "a5")

SKETCH = f"""\
program roslatency;
tick {TICK_MS};
states "run";
input trigger: number;
{"".join(f"input {name}: number;" for name in OTHERS)}
output echo: number;
var last = 0;
transition {{
  if (trigger > last) {{ last = trigger; echo(trigger); }}
  return "run";
}}
"""


def _entry(topic: str, field: bool = True) -> dict[str, Any]:
    return {"topic": topic, "type": "std_msgs/msg/Float64", **({"field": "data"} if field else {})}


def mapping_text() -> str:
    lines = ['[node]\nname = "bench_app"\n']
    for name in ("trigger", *OTHERS):
        lines.append(f'[inputs.{name}]\ntopic = "/bench/{name}"\ntype = "std_msgs/msg/Float64"\n'
                     f'field = "data"\nstale_ms = 1000\n')
    lines.append('[outputs.echo]\ntopic = "/bench/echo"\ntype = "std_msgs/msg/Float64"\n'
                 'field = "data"\n')
    return "\n".join(lines)


def scenario(triggers: int) -> dict[str, Any]:
    publish = {name: _entry(f"/bench/{name}") for name in ("trigger", *OTHERS)}
    script = [{"at_ms": 0, "name": name, "value": 0.0} for name in OTHERS]
    script += [{"at_ms": 500 + k * TRIGGER_EVERY_MS, "name": "trigger", "value": float(k)}
               for k in range(1, triggers + 1)]
    return {
        "node": "bench_robot", "publish": publish,
        "listen": {"echo": _entry("/bench/echo")},
        "script": script, "repeat_ms": TICK_MS,
        "end_ms": 500 + (triggers + 2) * TRIGGER_EVERY_MS,
    }


def latencies(events: list[dict[str, Any]]) -> list[float]:
    """ms from the first publish of each trigger value to the first echo of it."""
    published: dict[float, float] = {}
    heard: dict[float, float] = {}
    for e in events:
        if e["event"] == "published" and e["name"] == "trigger":
            published.setdefault(e["value"], e["t_ms"])
        elif e["event"] == "heard" and e["name"] == "echo" and e["t_ms"] is not None:
            heard.setdefault(e["value"], e["t_ms"])
    return [heard[v] - published[v] for v in sorted(published) if v in heard and v > 0]


async def measure(triggers: int, folder: Path) -> dict[str, Any]:
    from sortsketch.drivers.ros2 import load_mapping
    from sortsketch.drivers.ros2_fake_robot import FakeRobotProcess
    from sortsketch.language import load
    from sortsketch.session.ros import run_on_ros

    (folder / "bench.sks").write_text(SKETCH)
    (folder / "bench.toml").write_text(mapping_text())
    program = load(str(folder / "bench.sks"))
    mapping = load_mapping(str(folder / "bench.toml"), program)
    robot = FakeRobotProcess(scenario(triggers), folder)
    stop = asyncio.Event()
    window: dict[str, float] = {}

    def cpu_s() -> float:
        usage = resource.getrusage(resource.RUSAGE_SELF)
        return usage.ru_utime + usage.ru_stime

    ros: list[Any] = []
    ticks_per_s = os.sysconf("SC_CLK_TCK")

    def spin_cpu_s() -> float:
        tid = ros[0].spin_thread_id if ros else None
        if tid is None:
            return math.nan
        fields = Path(f"/proc/self/task/{tid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / ticks_per_s  # utime, stime

    async def measure_window() -> None:
        try:
            await robot.until("start", 120)
            await asyncio.sleep(1.0)  # past discovery and the first messages
            window["cpu0"], window["spin0"] = cpu_s(), spin_cpu_s()
            window["wall0"] = time.monotonic()
            await robot.until("end", 600)
            window["cpu1"], window["spin1"] = cpu_s(), spin_cpu_s()
            window["wall1"] = time.monotonic()
        finally:
            stop.set()

    await robot.start()
    measuring = asyncio.create_task(measure_window())
    try:
        result = await run_on_ros(program, program.initial_holes(), mapping, stop=stop,
                                  on_start=lambda sources: ros.append(sources["ros"]))
        await measuring
    finally:
        await robot.kill()
    lat = latencies(robot.events)
    wall = window["wall1"] - window["wall0"]
    received = sum(1 for e in robot.events if e["event"] == "published")
    return {
        "tick_ms": TICK_MS,
        "inputs": 1 + len(OTHERS),
        "triggers": triggers,
        "echoes_heard": len(lat),
        "latency_ms": {
            "median": round(statistics.median(lat), 1),
            "p95": round(sorted(lat)[max(0, int(0.95 * len(lat)) - 1)], 1),
            "max": round(max(lat), 1),
            "min": round(min(lat), 1),
            "mean": round(statistics.fmean(lat), 1),
        },
        "target_ms": TICK_MS + 20,
        "within_target": sum(v <= TICK_MS + 20 for v in lat),
        "cpu_percent_of_one_core": round(100 * (window["cpu1"] - window["cpu0"]) / wall, 1),
        "spin_thread_cpu_percent": round(100 * (window["spin1"] - window["spin0"]) / wall, 1),
        "measured_s": round(wall, 2),
        "ticks": result.n_ticks,
        "messages_published_by_robot": received,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--triggers", type=int, default=60)
    parser.add_argument("--out", default=None, metavar="FILE.json")
    args = parser.parse_args()
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    os.environ.setdefault("ROS_DOMAIN_ID", str(10 + os.getpid() % 80))
    with tempfile.TemporaryDirectory(prefix="ros-bench-") as folder:
        report = asyncio.run(measure(args.triggers, Path(folder)))
    text = json.dumps(report, indent=2)
    print(text)
    if args.out:
        from sortsketch.atomic import write_text_atomic

        write_text_atomic(args.out, text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
