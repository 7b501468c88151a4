"""Touchscreen driver: the robot's face page over HTTP and a websocket (aiohttp).

The server (127.0.0.1 by default) serves ``web/face.html``, ``face.js`` and
``face.css`` and a websocket at ``/ws``. Its sink is ``main``'s ``screen``
stream of ``{"show", "buttons", "state"}`` snapshots; each is pushed to every
connected page as ``{"type": "screen", ...}`` (and the last one to a page when
it connects). The page sends taps as ``{"type": "tap", "label": "Go back"}``;
a tap on a label becomes the event input named ``lowerCamel(label) +
"Tapped"`` ("Go back" -> ``goBackTapped``, "Next" -> ``nextTapped``), if the
program has such an input. Malformed messages are logged and ignored.

Binding to anything but loopback needs ``allow_remote=True`` and then an access
token (generated unless given) that the page and the websocket must present as
``?token=...``; :attr:`TouchscreenSource.url` includes it, for the command to
print. Handlers run on the asyncio loop that also runs the
:class:`~reactivex.scheduler.eventloop.AsyncIOScheduler` of the run, so taps
are emitted on the run's scheduler thread.

Lifecycle: the driver call builds the app; ``await source.start()`` binds the
port (:class:`SortsketchError` if taken), ``await source.stop()`` closes the
sockets; ``dispose()`` stops listening to the sink.
"""

from __future__ import annotations

import asyncio
import hmac
import ipaddress
import json
import logging
import re
import secrets
from collections.abc import Callable, Collection
from importlib import resources
from pathlib import Path
from typing import Any

from aiohttp import WSMsgType, web
from reactivex import Observable, Subject
from reactivex.abc import DisposableBase

from sortsketch.errors import SortsketchError, UsageError

log = logging.getLogger(__name__)

STATIC = {"/": "face.html", "/face.js": "face.js", "/face.css": "face.css"}
CONTENT_TYPES = {".html": "text/html", ".js": "text/javascript", ".css": "text/css"}


def tap_input(label: str) -> str:
    """``"Go back"`` -> ``"goBackTapped"``: words lower-camel-cased, plus ``Tapped``."""
    words = re.findall(r"[A-Za-z0-9]+", label)
    if not words:
        return ""
    head, *rest = words
    return head.lower() + "".join(w[:1].upper() + w[1:].lower() for w in rest) + "Tapped"


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def default_web_dir() -> Path:
    return Path(str(resources.files("sortsketch.web")))


class TouchscreenSource:
    """The page's taps as streams; the server's app, URL and lifecycle."""

    def __init__(
        self, host: str, port: int, token: str | None, tap_names: Collection[str], web_dir: Path
    ):
        self.host = host
        self.port = port
        self.token = token
        self.web_dir = web_dir
        self._taps: dict[str, Subject[bool]] = {name: Subject() for name in tap_names}
        self._sockets: set[web.WebSocketResponse] = set()
        self._screen: dict[str, Any] = {"show": "", "buttons": [], "state": ""}
        self._subscription: DisposableBase | None = None
        self._runner: web.AppRunner | None = None
        self.app = self._make_app()

    @property
    def url(self) -> str:
        query = f"?token={self.token}" if self.token else ""
        return f"http://{self.host}:{self.port}/{query}"

    def streams(self) -> dict[str, Observable[bool]]:
        return dict(self._taps)

    def setup(self, sink: Observable[dict[str, Any]]) -> None:
        self._subscription = sink.subscribe(self._show)

    def _make_app(self) -> web.Application:
        app = web.Application()
        for route, name in STATIC.items():
            app.router.add_get(route, self._static(name))
        app.router.add_get("/ws", self._websocket)
        return app

    def _authorized(self, request: web.Request) -> bool:
        if self.token is None:
            return True
        given = request.query.get("token", "")
        return hmac.compare_digest(given.encode(), self.token.encode())

    def _static(self, name: str) -> Callable[[web.Request], Any]:
        async def handler(request: web.Request) -> web.StreamResponse:
            if not self._authorized(request):
                raise web.HTTPForbidden(text="missing or wrong ?token=")
            path = self.web_dir / name
            return web.Response(
                body=path.read_bytes(), content_type=CONTENT_TYPES[path.suffix],
                headers={"Cache-Control": "no-store"},
            )

        return handler

    async def _websocket(self, request: web.Request) -> web.StreamResponse:
        if not self._authorized(request):
            raise web.HTTPForbidden(text="missing or wrong ?token=")
        ws = web.WebSocketResponse(heartbeat=10)
        await ws.prepare(request)
        self._sockets.add(ws)
        try:
            await ws.send_json({"type": "screen", **self._screen})
            async for message in ws:
                if message.type == WSMsgType.TEXT:
                    self.receive(message.data)
        finally:
            self._sockets.discard(ws)
        return ws

    def receive(self, text: str) -> None:
        """Handle one message from a page: a tap becomes an event; anything else is logged."""
        try:
            message = json.loads(text)
        except ValueError:
            log.warning("touchscreen: ignored a message that is not JSON: %.80r", text)
            return
        if not isinstance(message, dict) or message.get("type") != "tap":
            log.warning("touchscreen: ignored a message that is not a tap: %.80r", text)
            return
        label = message.get("label")
        if not isinstance(label, str) or label not in self._screen["buttons"]:
            log.warning("touchscreen: ignored a tap on a button not shown: %.80r", label)
            return
        subject = self._taps.get(tap_input(label))
        if subject is None:
            log.warning("touchscreen: the program has no input %s", tap_input(label))
            return
        subject.on_next(True)

    def _show(self, screen: dict[str, Any]) -> None:
        self._screen = dict(screen)
        data = {"type": "screen", **self._screen}
        for ws in list(self._sockets):
            if not ws.closed:
                asyncio.ensure_future(ws.send_json(data))

    async def start(self) -> None:
        """Bind the port and serve."""
        runner = web.AppRunner(self.app)
        await runner.setup()
        try:
            site = web.TCPSite(runner, self.host, self.port)
            await site.start()
        except OSError as e:
            await runner.cleanup()
            raise SortsketchError(
                f"touchscreen: cannot listen on {self.host}:{self.port} ({e.strerror})"
            ) from None
        self._runner = runner
        if self.port == 0 and runner.addresses:
            self.port = int(runner.addresses[0][1])

    async def stop(self) -> None:
        """Close the pages' sockets and the server."""
        for ws in list(self._sockets):
            await ws.close()
        if self._runner is not None:
            await self._runner.cleanup()
            self._runner = None

    def dispose(self) -> None:
        if self._subscription is not None:
            self._subscription.dispose()
            self._subscription = None


def make_touchscreen_driver(
    tap_names: Collection[str],
    host: str = "127.0.0.1",
    port: int = 8080,
    *,
    allow_remote: bool = False,
    token: str | None = None,
    web_dir: str | Path | None = None,
) -> Callable[[Observable[dict[str, Any]]], TouchscreenSource]:
    """A touchscreen driver; configuration is checked now, the port bound by ``start()``.

    Args:
        tap_names: the program's inputs taps may fire (e.g. ``goBackTapped``).
        host, port: where to listen (port 0: any free port).
        allow_remote: required to bind beyond loopback; then a token is used.
        token: the access token (generated when remote and not given).
        web_dir: folder of the face page (default: the installed ``sortsketch.web``).

    Raises:
        UsageError: a bad port, or a non-loopback host without ``allow_remote``.
    """
    if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
        raise UsageError(f"touchscreen: port must be 0..65535, got {port!r}")
    if not host:
        raise UsageError("touchscreen: empty host")
    remote = not is_loopback(host)
    if remote and not allow_remote:
        raise UsageError(
            f"touchscreen: refusing to serve on {host} (not loopback) without --allow-remote"
        )
    if remote and token is None:
        token = secrets.token_urlsafe(16)
    folder = Path(web_dir) if web_dir is not None else default_web_dir()
    if not (folder / "face.html").is_file():
        raise UsageError(f"touchscreen: no face.html in {folder}")

    def touchscreen_driver(sink: Observable[dict[str, Any]]) -> TouchscreenSource:
        source = TouchscreenSource(host, port, token, tap_names, folder)
        source.setup(sink)
        return source

    return touchscreen_driver
