"""The review web server: the page's three static files and the JSON API over aiohttp.

Only ``/``, ``/review.js`` and ``/review.css`` are served as files, read from the
installed ``sortsketch.web`` package; there is no static folder route, so no URL
can name another file. Recordings are addressed by the names the
:class:`~sortsketch.review.api.ReviewSession` gave them at start-up. See
``API.md`` next to this module for the endpoints, the access policy and the limits.

Access control is :mod:`sortsketch.netguard`'s, shared with the face page:
loopback by default, a token beyond it, same-origin JSON for every change.

Session work (file reads, runs, repair) runs in :class:`Workers`: daemon
threads, a bounded number at a time, each request answered within
``request_timeout`` seconds (503 after that), so one slow request cannot hold the
server; reads run side by side, changes one at a time. Stopping (SIGTERM, SIGINT)
never waits for a worker: files are written atomically, so a change cut short
leaves the previous file.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import signal
import threading
from collections.abc import Awaitable, Callable
from importlib import resources
from typing import Any

from aiohttp import web

from sortsketch.behaviour.diagram import GraphvizMissingError
from sortsketch.errors import SortsketchError
from sortsketch.netguard import (
    MAX_BODY_BYTES,
    RequestRefusedError,
    guard_middleware,
    listen_error,
    loads_limited,
    page_with_token,
    quiet_protocol_errors,
    refusal,
    secure_headers,
)
from sortsketch.review.api import DEFAULT_MAX_POINTS, NotFoundError, ReviewSession

log = logging.getLogger(__name__)

MAX_CORRECTIONS = 1000
"""Most corrections one PUT may save for a recording."""
WORKERS = 4
"""Session requests served at the same time."""
BUSY_WAIT_S = 5.0
"""How long a request waits for a free worker (or, for a change, for the previous
change to end) before it is answered 503."""
REQUEST_TIMEOUT_S = 120.0
"""How long a request's session work may take before it is answered 503 (a repair
over long recordings takes seconds; this bounds the pathological ones)."""

PAGES = {
    "/": ("review.html", "text/html"),
    "/review.js": ("review.js", "text/javascript"),
    "/review.css": ("review.css", "text/css"),
}

Handler = Callable[[web.Request], Awaitable[web.StreamResponse]]


class ServerBusyError(SortsketchError):
    """No worker (or no turn for a change) within the wait, or work beyond its timeout (503)."""


class Workers:
    """Runs session calls in daemon threads, at most ``size`` at once; changes one at a time.

    A thread cannot be stopped from outside, so a call that outlives its
    request's timeout keeps its slot (and, for a change, the turn) until it
    returns; later requests are then answered 503 after ``busy_wait`` instead of
    queueing without end. The threads are daemons, so the process can exit
    while one is still busy.

    Args:
        size: calls running at the same time.
        busy_wait: seconds a request waits for a slot or its turn.
        timeout: seconds a request waits for its call to return.
    """

    def __init__(self, size: int = WORKERS, busy_wait: float = BUSY_WAIT_S,
                 timeout: float = REQUEST_TIMEOUT_S):
        self.size = size
        self.busy_wait = busy_wait
        self.timeout = timeout
        self._slots: asyncio.Semaphore | None = None
        self._turn: asyncio.Lock | None = None

    async def run(self, fn: Callable[..., Any], *args: Any, exclusive: bool = False) -> Any:
        """``fn(*args)`` in a worker thread; ``exclusive``: after every earlier change ended.

        Raises:
            ServerBusyError: no slot or turn within ``busy_wait``, or no result within ``timeout``.
            Exception: whatever ``fn`` raised.
        """
        if self._slots is None or self._turn is None:
            self._slots, self._turn = asyncio.Semaphore(self.size), asyncio.Lock()
        held: list[asyncio.Semaphore | asyncio.Lock] = []
        try:
            if exclusive:
                await asyncio.wait_for(self._turn.acquire(), self.busy_wait)
                held.append(self._turn)
            await asyncio.wait_for(self._slots.acquire(), self.busy_wait)
            held.append(self._slots)
        except TimeoutError:
            for lock in held:
                lock.release()
            raise ServerBusyError(
                "the server is busy with other requests; try again in a moment"
            ) from None
        loop = asyncio.get_running_loop()
        future: asyncio.Future[Any] = loop.create_future()
        future.add_done_callback(_drop_result)  # a given-up call's error is not "unretrieved"

        def finish(ok: bool, value: Any) -> None:
            for lock in held:
                lock.release()
            if not future.done():
                if ok:
                    future.set_result(value)
                else:
                    future.set_exception(value)

        def work() -> None:
            try:
                outcome = (True, fn(*args))
            except Exception as e:
                outcome = (False, e)
            # RuntimeError: the loop has closed, the server stopped meanwhile
            with contextlib.suppress(RuntimeError):
                loop.call_soon_threadsafe(finish, *outcome)

        threading.Thread(target=work, name="review-worker", daemon=True).start()
        try:
            return await asyncio.wait_for(asyncio.shield(future), self.timeout)
        except TimeoutError:
            raise ServerBusyError(
                f"the request took longer than {self.timeout:g} s; "
                "its answer was given up (the work may still finish)"
            ) from None


def _drop_result(future: asyncio.Future[Any]) -> None:
    """Retrieve a call's outcome, so asyncio does not log a given-up one as never retrieved."""
    if not future.cancelled():
        future.exception()


SESSION_KEY: web.AppKey[ReviewSession] = web.AppKey("session", ReviewSession)
WORKERS_KEY: web.AppKey[Workers] = web.AppKey("workers", Workers)
TOKEN_KEY: web.AppKey[str] = web.AppKey("token", str)


@web.middleware
async def errors_as_json(request: web.Request, handler: Handler) -> web.StreamResponse:
    """Every failure becomes JSON ``{"error": MESSAGE}``: 404 for unknown recordings and
    URLs, 403 for refused requests, 503 when busy or without Graphviz, 400 for any other user error, 500
    (with a generic message; the traceback goes to the server's log only) for bugs."""
    try:
        return await handler(request)
    except NotFoundError as e:
        return refusal(404, str(e))
    except RequestRefusedError as e:
        return refusal(403, str(e))
    except (ServerBusyError, GraphvizMissingError) as e:
        return refusal(503, str(e))
    except SortsketchError as e:
        return refusal(400, str(e))
    except web.HTTPRequestEntityTooLarge:
        return refusal(413, f"the request body is larger than {MAX_BODY_BYTES} bytes")
    except web.HTTPNotFound:
        return refusal(404, "no such page or API route")  # the path is not echoed back
    except web.HTTPMethodNotAllowed:
        return refusal(405, f"{request.method[:20]} is not allowed on {request.path[:200]}")
    except web.HTTPException as e:
        if e.status >= 400:
            return refusal(e.status, e.reason)
        raise
    except Exception:
        log.exception("review: a bug while answering %s %s", request.method, request.path)
        return refusal(500, "internal error (a bug in sortsketch); the server log has details")


async def _work(request: web.Request, fn: Callable[..., Any], *args: Any) -> Any:
    """Read-only session work, side by side with other reads."""
    return await request.app[WORKERS_KEY].run(fn, *args)


async def _change(request: web.Request, fn: Callable[..., Any], *args: Any) -> Any:
    """Session work that writes (corrections, repair, save), one at a time."""
    return await request.app[WORKERS_KEY].run(fn, *args, exclusive=True)


async def _json_body(request: web.Request) -> Any:
    """The body as JSON, within the size and depth limits (:func:`loads_limited`).

    Parsed by a worker: a 1 MiB array of numbers takes a few tenths of a second,
    which the event loop (serving every other request) should not spend.
    """
    data = await request.read()
    return await request.app[WORKERS_KEY].run(loads_limited, data, "the request body")


async def page(request: web.Request) -> web.Response:
    """The page's static files (the review page, its script and style)."""
    name, content_type = PAGES[request.path]
    body = resources.files("sortsketch.web").joinpath(name).read_bytes()
    if name.endswith(".html"):
        token = request.app.get(TOKEN_KEY)
        body = page_with_token(body.decode(), token, ["review.js", "review.css"]).encode()
    return web.Response(body=body, content_type=content_type, headers={"Cache-Control": "no-store"})


async def list_recordings(request: web.Request) -> web.Response:
    """GET /api/recordings: the recordings in the folder, with their sketches."""
    session = request.app[SESSION_KEY]
    return web.json_response({"recordings": await _work(request, session.list_recordings)})


async def get_recording(request: web.Request) -> web.Response:
    """GET /api/recordings/{name}: one recording's traces, decimated to ``max_points``."""
    text = request.query.get("max_points", str(DEFAULT_MAX_POINTS))
    try:
        max_points = int(text)
    except ValueError:
        raise SortsketchError(f"max_points must be an integer, not {text[:40]!r}") from None
    session = request.app[SESSION_KEY]
    data = await _work(request, session.recording, request.match_info["name"], max_points)
    return web.json_response(data)


async def get_tick(request: web.Request) -> web.Response:
    """GET /api/recordings/{name}/ticks/{tick}: why the program did what it did on tick N."""
    text = request.match_info["tick"]
    try:
        tick = int(text)
    except ValueError:
        raise SortsketchError(f"a tick is an integer, not {text[:40]!r}") from None
    session = request.app[SESSION_KEY]
    return web.json_response(
        await _work(request, session.explain_tick, request.match_info["name"], tick)
    )


DIAGRAM_CSP = "default-src 'none'; style-src 'unsafe-inline'; frame-ancestors 'none'"
"""The diagram opened on its own runs nothing (Graphviz writes no script; this makes sure)."""


async def get_diagram(request: web.Request) -> web.Response:
    """GET /api/diagram: the state diagram (recorded or repaired holes) as SVG."""
    name = request.query.get("recording")
    if not name:
        raise SortsketchError("the diagram needs ?recording=NAME")
    session = request.app[SESSION_KEY]
    svg = await _work(request, session.diagram, name, request.query.get("holes", "recorded"))
    return web.Response(text=svg, content_type="image/svg+xml",
                        headers={"Cache-Control": "no-store",
                                 "Content-Security-Policy": DIAGRAM_CSP})


async def get_corrections(request: web.Request) -> web.Response:
    """GET /api/recordings/{name}/corrections: the programmer's corrections of a recording."""
    session = request.app[SESSION_KEY]
    data = await _work(request, session.get_corrections, request.match_info["name"])
    return web.json_response(data)


async def put_corrections(request: web.Request) -> web.Response:
    """PUT /api/recordings/{name}/corrections: replace a recording's corrections (saved atomically)."""
    session = request.app[SESSION_KEY]
    name = request.match_info["name"]
    session.entry(name)  # 404 before reading the body
    body = await _json_body(request)
    if isinstance(body, list) and len(body) > MAX_CORRECTIONS:
        raise SortsketchError(
            f"at most {MAX_CORRECTIONS} corrections per recording, got {len(body)}"
        )
    data = await _change(request, session.put_corrections, name, body)
    return web.json_response(data)


async def post_repair(request: web.Request) -> web.Response:
    """POST /api/repair: repair the holes from the recordings' evidence."""
    body = await _json_body(request)
    if not isinstance(body, dict):
        raise SortsketchError('the repair request is a JSON object {"recordings": [...]}')
    names = body.get("recordings")
    if isinstance(names, list) and len(names) != len({repr(n) for n in names}):
        raise SortsketchError("recordings: each recording may be named once")
    session = request.app[SESSION_KEY]
    data = await _change(request, session.repair, names, body.get("method", "bayes"))
    return web.json_response(data)


async def post_save(request: web.Request) -> web.Response:
    """POST /api/repair/save: write the repaired holes (holes file or behaviour folder)."""
    session = request.app[SESSION_KEY]
    return web.json_response(await _change(request, session.save_repair))


def make_app(
    session: ReviewSession, token: str | None = None, workers: Workers | None = None
) -> web.Application:
    """The aiohttp application over a session whose :meth:`~ReviewSession.setup` has run.

    Args:
        session: the recordings under review.
        token: the access token every request must present (``None``: loopback,
            no token); see :func:`sortsketch.netguard.check_bind`.
        workers: where session work runs (default: :class:`Workers` with the
            module's limits; tests pass short waits).
    """
    app = web.Application(
        middlewares=[errors_as_json, guard_middleware(token)], client_max_size=MAX_BODY_BYTES
    )
    secure_headers(app)
    app[SESSION_KEY] = session
    app[WORKERS_KEY] = workers or Workers()
    if token is not None:
        app[TOKEN_KEY] = token
    for path in PAGES:
        app.router.add_get(path, page)
    app.router.add_get("/api/recordings", list_recordings)
    app.router.add_get("/api/recordings/{name}", get_recording)
    app.router.add_get("/api/recordings/{name}/ticks/{tick}", get_tick)
    app.router.add_get("/api/recordings/{name}/corrections", get_corrections)
    app.router.add_get("/api/diagram", get_diagram)
    app.router.add_put("/api/recordings/{name}/corrections", put_corrections)
    app.router.add_post("/api/repair", post_repair)
    app.router.add_post("/api/repair/save", post_save)
    return app


async def serve_until_stopped(
    app: web.Application,
    host: str,
    port: int,
    on_start: Callable[[int], None] | None = None,
    stop: asyncio.Event | None = None,
) -> None:
    """Serve ``app`` on ``host:port`` until SIGTERM or SIGINT (or ``stop`` is set).

    Stopping closes the listening socket, gives requests in flight 50 ms and
    cancels them; it never waits for a worker thread.

    Raises:
        SortsketchError: the port is taken, or the address cannot be bound.
    """
    quiet_protocol_errors()
    runner = web.AppRunner(app, shutdown_timeout=0.05, access_log=None)
    await runner.setup()
    site = web.TCPSite(runner, host, port)
    try:
        await site.start()
    except OSError as e:
        await runner.cleanup()
        raise listen_error("review", host, port, e) from None
    stop = stop or asyncio.Event()
    loop = asyncio.get_running_loop()
    signals = (signal.SIGINT, signal.SIGTERM)
    for sig in signals:
        loop.add_signal_handler(sig, stop.set)
    try:
        if on_start is not None:
            on_start(int(runner.addresses[0][1]) if runner.addresses else port)
        await stop.wait()
    finally:
        for sig in signals:
            loop.remove_signal_handler(sig)
        await runner.cleanup()


def serve(
    session: ReviewSession,
    host: str = "127.0.0.1",
    port: int = 8765,
    token: str | None = None,
    on_start: Callable[[int], None] | None = None,
) -> None:
    """Run the review server until SIGTERM/SIGINT (blocks); ``on_start`` gets the bound port."""
    asyncio.run(serve_until_stopped(make_app(session, token), host, port, on_start))
