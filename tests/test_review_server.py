"""The review server's HTTP layer: bounded workers (503, never a hang), 500s without
tracebacks, stopping on SIGTERM/SIGINT within a second while a worker is busy, and
one-line errors for busy and invalid ports.

Slow session work is injected as a function that blocks on a ``threading.Event``
the test sets, so "slow" does not depend on the machine's speed; the waits that
are real (``busy_wait``, ``timeout``) only bound how long the test takes.
"""

from __future__ import annotations

import asyncio
import json
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import aiohttp
import pytest
from browser import free_port
from test_review_api import write_neck_recording

from sortsketch.cli import main
from sortsketch.errors import SortsketchError
from sortsketch.review.api import ReviewSession
from sortsketch.review.server import Workers, make_app, serve_until_stopped

JSON = {"Content-Type": "application/json"}
SORTSKETCH = str(Path(sys.executable).with_name("sortsketch"))


@pytest.fixture
def folder(tmp_path: Path) -> Path:
    write_neck_recording(tmp_path / "a.jsonl")
    return tmp_path


@pytest.fixture
def release() -> Iterator[threading.Event]:
    """Set at the end of every test, so no blocked worker outlives it."""
    event = threading.Event()
    yield event
    event.set()


def session_of(folder: Path) -> ReviewSession:
    session = ReviewSession([folder])
    session.setup()
    return session


def blocking(release: threading.Event, started: threading.Event | None = None) -> Any:
    """A session method that returns only once ``release`` is set."""

    def call(*_args: Any) -> Any:
        if started is not None:
            started.set()
        release.wait(30)
        return {"released": True}

    return call


async def test_a_hung_change_makes_later_changes_503_but_reads_still_answer(
    folder: Path, aiohttp_client: Any, release: threading.Event
) -> None:
    session = session_of(folder)
    started = threading.Event()
    session.put_corrections = blocking(release, started)  # type: ignore[method-assign]
    client = await aiohttp_client(make_app(session, workers=Workers(busy_wait=0.2)))
    hung = asyncio.ensure_future(client.put("/api/recordings/a.jsonl/corrections", json=[]))
    assert await asyncio.to_thread(started.wait, 10)
    second = await client.post("/api/repair", json={"recordings": ["a.jsonl"]})
    assert second.status == 503
    assert await second.json() == {
        "error": "the server is busy with other requests; try again in a moment"
    }
    read = await client.get("/api/recordings/a.jsonl/ticks/35")
    assert read.status == 200 and (await read.json())["state"] == "left1"
    release.set()
    assert (await hung).status == 200
    again = await client.post("/api/repair/save")
    assert (again.status, await again.json()) == (400, {"error": "nothing to save: run Repair first"})


async def test_work_beyond_the_timeout_is_a_503_and_keeps_its_slot_until_it_ends(
    folder: Path, aiohttp_client: Any, release: threading.Event
) -> None:
    session = session_of(folder)
    slow = blocking(release)
    fast = session.list_recordings
    session.list_recordings = slow  # type: ignore[method-assign]
    client = await aiohttp_client(
        make_app(session, workers=Workers(size=1, busy_wait=0.2, timeout=0.3))
    )
    resp = await client.get("/api/recordings")
    assert resp.status == 503
    assert await resp.json() == {
        "error": "the request took longer than 0.3 s; "
        "its answer was given up (the work may still finish)"
    }
    busy = await client.get("/api/recordings/a.jsonl/corrections")
    assert busy.status == 503  # the one worker is still in the given-up call
    session.list_recordings = fast  # type: ignore[method-assign]
    release.set()
    for _ in range(100):  # the slot frees when the thread returns
        resp = await client.get("/api/recordings")
        if resp.status == 200:
            break
    assert resp.status == 200
    assert [r["name"] for r in (await resp.json())["recordings"]] == ["a.jsonl"]


async def test_a_bug_is_a_500_with_a_generic_json_error_and_the_traceback_only_in_the_log(
    folder: Path, aiohttp_client: Any, caplog: Any
) -> None:
    session = session_of(folder)

    def broken(*_args: Any) -> Any:
        raise ZeroDivisionError("secret detail")

    session.explain_tick = broken  # type: ignore[method-assign]
    client = await aiohttp_client(make_app(session))
    resp = await client.get("/api/recordings/a.jsonl/ticks/1")
    assert resp.status == 500
    assert await resp.json() == {
        "error": "internal error (a bug in sortsketch); the server log has details"
    }
    assert "ZeroDivisionError" in caplog.text and "Traceback" in caplog.text


async def test_the_server_stops_within_a_second_while_a_worker_is_busy(
    folder: Path, release: threading.Event
) -> None:
    session = session_of(folder)
    started = threading.Event()
    session.explain_tick = blocking(release, started)  # type: ignore[method-assign]
    stop, bound = asyncio.Event(), asyncio.get_running_loop().create_future()
    port = free_port()
    task = asyncio.create_task(
        serve_until_stopped(make_app(session), "127.0.0.1", port, bound.set_result, stop)
    )
    await asyncio.wait_for(bound, 10)
    async with aiohttp.ClientSession() as http:
        request = asyncio.ensure_future(http.get(f"http://127.0.0.1:{port}/api/recordings/a.jsonl/ticks/1"))
        assert await asyncio.to_thread(started.wait, 10)
        begun = time.monotonic()
        stop.set()
        await asyncio.wait_for(task, 5)
        assert time.monotonic() - begun < 1.0
        with pytest.raises(aiohttp.ClientError):
            await request  # cut off, never answered
    assert not release.is_set()  # the worker was still blocked when the server had stopped


@pytest.fixture
def busy_port() -> Iterator[int]:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        yield int(s.getsockname()[1])


async def test_a_busy_port_is_one_clear_error(folder: Path, busy_port: int) -> None:
    with pytest.raises(SortsketchError) as err:
        await serve_until_stopped(make_app(session_of(folder)), "127.0.0.1", busy_port)
    assert str(err.value) == f"review: cannot listen on 127.0.0.1:{busy_port}: the port is already in use"


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--port", "99999"], "review: port must be 0..65535, got 99999"),
        (["--port", "-1"], "review: port must be 0..65535, got -1"),
        (["--host", "0.0.0.0"],
         "review: refusing to serve on 0.0.0.0 (not loopback) without --allow-remote"),
        (["--host", "192.168.1.20", "--port", "0"],
         "review: refusing to serve on 192.168.1.20 (not loopback) without --allow-remote"),
        (["--host", "0.0.0.0", "--allow-remote", "--token", "short"],
         "review: a token is 16 to 256 characters of A-Z a-z 0-9 _ ~ . -"),
        (["--host", "nosuch.invalid", "--allow-remote", "--port", "0"], None),
    ],
)
def test_bad_addresses_end_the_review_command_with_one_line_and_status_2(
    folder: Path, capsys: Any, flags: list[str], message: str | None
) -> None:
    assert main(["review", str(folder), *flags]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    if message is not None:
        assert err == f"sortsketch: error: {message}\n"
    else:
        assert err.startswith("sortsketch: error: review: cannot listen on nosuch.invalid:0: ")


def test_the_review_command_on_a_busy_port_is_one_line_and_status_2(
    folder: Path, capsys: Any, busy_port: int
) -> None:
    assert main(["review", str(folder), "--port", str(busy_port)]) == 2
    assert capsys.readouterr().err == (
        f"sortsketch: error: review: cannot listen on 127.0.0.1:{busy_port}: "
        "the port is already in use\n"
    )


# -- the real command in a subprocess ---------------------------------------------


def start_review(folder: Path, *flags: str) -> tuple[subprocess.Popen[str], str]:
    """``sortsketch review FOLDER --port 0 FLAGS``; return the process and its printed URL."""
    proc = subprocess.Popen(
        [SORTSKETCH, "review", str(folder), "--port", "0", *flags],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    assert proc.stderr is not None
    line = proc.stderr.readline()
    found = re.search(r"open (http://\S+)", line)
    assert found, line + proc.stderr.read()
    return proc, found.group(1)


def threads_of(pid: int) -> int:
    status = Path(f"/proc/{pid}/status").read_text()
    return int(re.search(r"^Threads:\s+(\d+)", status, re.M).group(1))  # type: ignore[union-attr]


@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="needs Linux /proc")
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_the_review_command_exits_within_a_second_of_a_signal_with_a_request_in_flight(
    tmp_path: Path, sig: signal.Signals
) -> None:
    # 60 000 ticks: explaining one tick first runs the whole recording (seconds).
    write_neck_recording(tmp_path / "long.jsonl", n_ticks=60_000)
    proc, url = start_review(tmp_path)
    try:
        idle = threads_of(proc.pid)
        port = int(url.rsplit(":", 1)[1].strip("/"))
        client = socket.create_connection(("127.0.0.1", port), timeout=30)
        client.sendall(b"GET /api/recordings/long.jsonl/ticks/59999 HTTP/1.1\r\n"
                       b"Host: 127.0.0.1\r\n\r\n")
        deadline = time.monotonic() + 10
        while threads_of(proc.pid) <= idle:  # the worker thread has started
            assert time.monotonic() < deadline, "no worker thread started"
            time.sleep(0.01)
        begun = time.monotonic()
        proc.send_signal(sig)
        code = proc.wait(timeout=10)
        took = time.monotonic() - begun
        assert client.recv(100) == b""  # the request was cut off, never answered
        client.close()
    finally:
        proc.kill()
        proc.wait()
    assert took < 1.0, f"took {took:.2f} s to exit"
    assert code == 0
    assert proc.stderr is not None
    assert proc.stderr.read() == "sortsketch review: stopped\n"


def test_the_review_command_beyond_loopback_prints_a_token_that_every_request_needs(
    folder: Path,
) -> None:
    proc, url = start_review(folder, "--host", "0.0.0.0", "--allow-remote")
    try:
        token = url.split("?token=")[1]
        assert re.fullmatch(r"[A-Za-z0-9_-]{22}", token)
        port = int(url.split(":")[2].split("/")[0])

        async def ask() -> list[int]:
            connector = aiohttp.TCPConnector(local_addr=("127.0.0.2", 0))
            async with aiohttp.ClientSession(connector=connector) as http:
                base = f"http://127.0.0.1:{port}"
                answers = []
                for path in ("/", "/api/recordings", f"/?token={token}",
                             f"/api/recordings?token={token}"):
                    async with http.get(base + path) as resp:
                        answers.append(resp.status)
                async with http.post(base + "/api/repair/save", data=b"{}",
                                     headers={**JSON, "X-Sortsketch-Token": token}) as resp:
                    answers.append(resp.status)
                    assert json.loads(await resp.text()) == {
                        "error": "nothing to save: run Repair first"}
                return answers

        assert asyncio.run(ask()) == [403, 403, 200, 200, 400]
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=10)
    assert proc.returncode == 0



def test_malformed_http_gets_a_400_and_one_log_line_never_a_traceback(folder: Path) -> None:
    proc, url = start_review(folder)
    port = int(url.rsplit(":", 1)[1].strip("/"))
    malformed = [
        b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\nX: " + b"a" * 9000 + b"\r\n\r\n",
        b"PUT /api/recordings/a.jsonl/corrections HTTP/1.1\r\nHost: 127.0.0.1\r\n"
        b"Content-Type: application/json\r\nContent-Length: abc\r\n\r\n[]",
        b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\nTransfer-Encoding: chunked\r\n\r\nzz\r\n",
    ]
    try:
        for raw in malformed:
            with socket.create_connection(("127.0.0.1", port), timeout=10) as client:
                client.sendall(raw)
                assert client.recv(100).startswith(b"HTTP/1.0 400 Bad Request")
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=10)
    assert proc.stderr is not None
    lines = proc.stderr.read().splitlines()
    assert lines[-1] == "sortsketch review: stopped"
    assert len(lines) == len(malformed) + 1, lines
    for line in lines[:-1]:
        assert line.startswith("refused a malformed HTTP request from 127.0.0.1: "), line
