"""The review web server: the page's three static files and the JSON API over aiohttp.

Only ``/``, ``/review.js`` and ``/review.css`` are served as files, read from the
installed ``sortsketch.web`` package; there is no static folder route, so no URL
can name another file. Recordings are addressed by the names the
:class:`~sortsketch.review.api.ReviewSession` gave them at start-up. See
``API.md`` next to this module for the endpoints.
"""

from __future__ import annotations

import asyncio
import json
from collections.abc import Awaitable, Callable
from functools import partial
from importlib import resources
from typing import Any

from aiohttp import web

from sortsketch.errors import SortsketchError
from sortsketch.review.api import DEFAULT_MAX_POINTS, NotFoundError, ReviewSession

SESSION_KEY: web.AppKey[ReviewSession] = web.AppKey("session", ReviewSession)
LOCK_KEY: web.AppKey[asyncio.Lock] = web.AppKey("lock", asyncio.Lock)

PAGES = {
    "/": ("review.html", "text/html"),
    "/review.js": ("review.js", "text/javascript"),
    "/review.css": ("review.css", "text/css"),
}

Handler = Callable[[web.Request], Awaitable[web.StreamResponse]]


def _error(status: int, message: str) -> web.Response:
    return web.json_response({"error": message}, status=status)


@web.middleware
async def errors_as_json(request: web.Request, handler: Handler) -> web.StreamResponse:
    """Every failure becomes JSON ``{"error": MESSAGE}``: 404 for unknown recordings and
    URLs, 400 for any other user error, 500 (with a generic message) for bugs."""
    try:
        return await handler(request)
    except NotFoundError as e:
        return _error(404, str(e))
    except SortsketchError as e:
        return _error(400, str(e))
    except web.HTTPException as e:
        if e.status >= 400:
            return _error(e.status, e.reason)
        raise


async def _run(request: web.Request, fn: Callable[..., Any], *args: Any) -> Any:
    """Run session work (file reads, repair) off the event loop, one request at a time."""
    async with request.app[LOCK_KEY]:
        return await asyncio.get_running_loop().run_in_executor(None, partial(fn, *args))


async def _json_body(request: web.Request) -> Any:
    try:
        return json.loads(await request.text())
    except ValueError:
        raise SortsketchError("the request body is not valid JSON") from None


async def page(request: web.Request) -> web.Response:
    name, content_type = PAGES[request.path]
    body = resources.files("sortsketch.web").joinpath(name).read_bytes()
    return web.Response(body=body, content_type=content_type, headers={"Cache-Control": "no-cache"})


async def list_recordings(request: web.Request) -> web.Response:
    session = request.app[SESSION_KEY]
    return web.json_response({"recordings": await _run(request, session.list_recordings)})


async def get_recording(request: web.Request) -> web.Response:
    text = request.query.get("max_points", str(DEFAULT_MAX_POINTS))
    try:
        max_points = int(text)
    except ValueError:
        raise SortsketchError(f"max_points must be an integer, not {text!r}") from None
    session = request.app[SESSION_KEY]
    data = await _run(request, session.recording, request.match_info["name"], max_points)
    return web.json_response(data)


async def get_tick(request: web.Request) -> web.Response:
    text = request.match_info["tick"]
    try:
        tick = int(text)
    except ValueError:
        raise SortsketchError(f"a tick is an integer, not {text!r}") from None
    session = request.app[SESSION_KEY]
    return web.json_response(
        await _run(request, session.explain_tick, request.match_info["name"], tick)
    )


async def get_corrections(request: web.Request) -> web.Response:
    session = request.app[SESSION_KEY]
    data = await _run(request, session.get_corrections, request.match_info["name"])
    return web.json_response(data)


async def put_corrections(request: web.Request) -> web.Response:
    session = request.app[SESSION_KEY]
    body = await _json_body(request)
    data = await _run(request, session.put_corrections, request.match_info["name"], body)
    return web.json_response(data)


async def post_repair(request: web.Request) -> web.Response:
    body = await _json_body(request)
    if not isinstance(body, dict):
        raise SortsketchError('the repair request is a JSON object {"recordings": [...]}')
    session = request.app[SESSION_KEY]
    data = await _run(
        request, session.repair, body.get("recordings"), body.get("method", "bayes")
    )
    return web.json_response(data)


async def post_save(request: web.Request) -> web.Response:
    session = request.app[SESSION_KEY]
    return web.json_response(await _run(request, session.save_repair))


def make_app(session: ReviewSession) -> web.Application:
    """The aiohttp application over a session whose :meth:`~ReviewSession.setup` has run."""
    app = web.Application(middlewares=[errors_as_json], client_max_size=4 * 1024 * 1024)
    app[SESSION_KEY] = session
    app[LOCK_KEY] = asyncio.Lock()
    for path in PAGES:
        app.router.add_get(path, page)
    app.router.add_get("/api/recordings", list_recordings)
    app.router.add_get("/api/recordings/{name}", get_recording)
    app.router.add_get("/api/recordings/{name}/ticks/{tick}", get_tick)
    app.router.add_get("/api/recordings/{name}/corrections", get_corrections)
    app.router.add_put("/api/recordings/{name}/corrections", put_corrections)
    app.router.add_post("/api/repair", post_repair)
    app.router.add_post("/api/repair/save", post_save)
    return app


def serve(session: ReviewSession, host: str = "127.0.0.1", port: int = 8765) -> None:
    """Run the review server until interrupted (blocks)."""
    web.run_app(make_app(session), host=host, port=port, print=None)
