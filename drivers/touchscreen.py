"""Touchscreen driver: the robot's face page over HTTP and a websocket (aiohttp).

The server (127.0.0.1 by default) serves ``web/face.html``, ``face.js`` and
``face.css`` and a websocket at ``/ws``. Its sink is ``main``'s ``screen``
stream of ``{"show", "buttons", "state"}`` snapshots; each is pushed to every
connected page as ``{"type": "screen", ...}`` (and the last one to a page when
it connects). The page sends taps as ``{"type": "tap", "label": "Go back"}``;
a tap on a label becomes the event input named ``lowerCamel(label) +
"Tapped"`` ("Go back" -> ``goBackTapped``, "Next" -> ``nextTapped``), if the
program has such an input. Malformed messages (not JSON, nested deeper than
:data:`~sortsketch.limits.MAX_JSON_DEPTH`, over :data:`MAX_MESSAGE_BYTES`)
are logged in one line and ignored; an oversized one closes that socket (the
page reconnects).

Access follows :mod:`sortsketch.netguard`, as the review server does: binding
to anything but loopback needs ``allow_remote=True`` and then an access token
(generated unless given) that every request (page, script, style, websocket)
must present as ``?token=...``; :attr:`TouchscreenSource.url` includes it, for
the command to print, and the served page passes it on to its script and style.
The websocket handshake must come from the page's own origin (a browser always
sends ``Origin``), so another site open in the robot's browser cannot tap.
Handlers run on the asyncio loop that also runs the
:class:`~reactivex.scheduler.eventloop.AsyncIOScheduler` of the run, so taps
are emitted on the run's scheduler thread.

Lifecycle: the driver call builds the app; ``await source.start()`` binds the
port (:class:`SortsketchError` if taken), ``await source.stop()`` closes the
sockets; ``dispose()`` stops listening to the sink.
"""

from __future__ import annotations

import asyncio
import logging
import re
from collections.abc import Callable, Collection
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any

from aiohttp import WSMsgType, web
from reactivex import Observable, Subject
from reactivex.abc import DisposableBase

from sortsketch.errors import UsageError
from sortsketch.netguard import (
    JsonRequestError,
    check_bind,
    guard_middleware,
    listen_error,
    loads_limited,
    page_with_token,
    quiet_protocol_errors,
    secure_headers,
)

if TYPE_CHECKING:
    from sortsketch.language import Program
    from sortsketch.runtime.run import Driver

log = logging.getLogger(__name__)

STATIC = {"/": "face.html", "/face.js": "face.js", "/face.css": "face.css"}
CONTENT_TYPES = {".html": "text/html", ".js": "text/javascript", ".css": "text/css"}
MAX_MESSAGE_BYTES = 64 * 1024
"""Largest websocket message from a page (a tap is ~40 bytes)."""


def tap_input(label: str) -> str:
    """``"Go back"`` -> ``"goBackTapped"``: words lower-camel-cased, plus ``Tapped``."""
    words = re.findall(r"[A-Za-z0-9]+", label)
    if not words:
        return ""
    head, *rest = words
    return head.lower() + "".join(w[:1].upper() + w[1:].lower() for w in rest) + "Tapped"


def tap_inputs(program: Program) -> list[str]:
    """The inputs of ``program`` a tap can fire, in declaration order.

    Those are its ``event`` inputs named like :func:`tap_input` names them
    (ending in ``Tapped``), whether a ``feedback`` line gives them a meaning or
    not: the page and the simulated person both fire them.
    """
    return [n for n, k in program.inputs.items() if k == "event" and n.endswith("Tapped")]


def default_web_dir() -> Path:
    """The page's files shipped in the package (``sortsketch.web``)."""
    return Path(str(resources.files("sortsketch.web")))


class TouchscreenSource:
    """The page's taps as streams; the server's app, URL and lifecycle."""

    def __init__(
        self, host: str, port: int, token: str | None, tap_names: Collection[str], web_dir: Path
    ):
        """A page for ``host:port`` serving ``web_dir`` with one stream per tap; :meth:`start`
        binds the port."""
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
        """The page's address, with its token if it has one."""
        query = f"?token={self.token}" if self.token else ""
        return f"http://{self.host}:{self.port}/{query}"

    def streams(self) -> dict[str, Observable[bool]]:
        """Tap input name (``nextTapped``, ...) -> its taps on the page (hot)."""
        return dict(self._taps)

    def setup(self, sink: Observable[dict[str, Any]]) -> None:
        """Show every screen of ``sink`` (``{"show", "buttons", "state"}``) on the open pages."""
        self._subscription = sink.subscribe(self._show)

    def _make_app(self) -> web.Application:
        app = web.Application(
            middlewares=[guard_middleware(self.token, MAX_MESSAGE_BYTES, log, "touchscreen")],
            client_max_size=MAX_MESSAGE_BYTES,
        )
        secure_headers(app)
        for route, name in STATIC.items():
            app.router.add_get(route, self._static(name))
        app.router.add_get("/ws", self._websocket)
        return app

    def _static(self, name: str) -> Callable[[web.Request], Any]:
        async def handler(request: web.Request) -> web.StreamResponse:
            path = self.web_dir / name
            body = path.read_bytes()
            if path.suffix == ".html":
                assets = [n for n in STATIC.values() if n != name]
                body = page_with_token(body.decode(), self.token, assets).encode()
            return web.Response(
                body=body, content_type=CONTENT_TYPES[path.suffix],
                headers={"Cache-Control": "no-store"},
            )

        return handler

    async def _websocket(self, request: web.Request) -> web.StreamResponse:
        ws = web.WebSocketResponse(heartbeat=10, max_msg_size=MAX_MESSAGE_BYTES)
        await ws.prepare(request)
        self._sockets.add(ws)
        try:
            await ws.send_json({"type": "screen", **self._screen})
            async for message in ws:
                if message.type == WSMsgType.TEXT:
                    self.receive(message.data)
                elif message.type == WSMsgType.BINARY:
                    log.warning("touchscreen: ignored a binary message")
                elif message.type == WSMsgType.ERROR:
                    log.warning("touchscreen: closed a socket: %s", ws.exception())
        finally:
            self._sockets.discard(ws)
        return ws

    def receive(self, text: str) -> None:
        """Handle one message from a page: a tap becomes an event; anything else is logged."""
        try:
            message = loads_limited(text, "the message", max_bytes=MAX_MESSAGE_BYTES)
        except JsonRequestError as e:
            log.warning("touchscreen: ignored a message (%s): %.80r", e, text)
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
        quiet_protocol_errors()
        runner = web.AppRunner(self.app, shutdown_timeout=1.0)
        await runner.setup()
        try:
            site = web.TCPSite(runner, self.host, self.port)
            await site.start()
        except OSError as e:
            await runner.cleanup()
            raise listen_error("touchscreen", self.host, self.port, e) from None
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
        """Stop showing screens (idempotent); :meth:`stop` closes the server."""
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
) -> Driver[dict[str, Any], TouchscreenSource]:
    """A touchscreen driver; configuration is checked now, the port bound by ``start()``.

    Args:
        tap_names: the program's inputs taps may fire (e.g. ``goBackTapped``).
        host, port: where to listen (port 0: any free port).
        allow_remote: required to bind beyond loopback; then a token is used.
        token: the access token (generated when remote and not given).
        web_dir: folder of the face page (default: the installed ``sortsketch.web``).

    Raises:
        UsageError: a bad port or token, or a non-loopback host without ``allow_remote``
            (:func:`sortsketch.netguard.check_bind`).
    """
    token = check_bind("touchscreen", host, port, allow_remote=allow_remote, token=token)
    folder = Path(web_dir) if web_dir is not None else default_web_dir()
    if not (folder / "face.html").is_file():
        raise UsageError(f"touchscreen: no face.html in {folder}")

    def touchscreen_driver(sink: Observable[dict[str, Any]]) -> TouchscreenSource:
        source = TouchscreenSource(host, port, token, tap_names, folder)
        source.setup(sink)
        return source

    return touchscreen_driver
