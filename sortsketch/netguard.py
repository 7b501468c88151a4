"""Access control and input limits shared by our two web servers (review page, face page).

Both servers follow one policy, enforced by :func:`guard_middleware` (HTTP) and
:func:`check_websocket` (the face page's websocket handshake):

* **Bind**: loopback by default. Any other address needs ``allow_remote`` and then
  an access token (:func:`check_bind` generates one with :mod:`secrets` unless
  given); a token can also be asked for on loopback.
* **Token**: when a server has one, *every* request (pages, scripts, API,
  websocket) must present it, as ``?token=...`` or the ``X-Sortsketch-Token``
  header; else 403.
* **Host**: without a token, the ``Host`` header must name a loopback address or
  ``localhost``, so a page whose DNS name was re-bound to 127.0.0.1 (DNS
  rebinding) cannot read or write anything.
* **Origin**: a request (or websocket) that carries ``Origin`` must come from the
  server's own origin; ``Sec-Fetch-Site``, when sent, must be ``same-origin`` or
  ``none``. Browsers always send ``Origin`` on websockets and on PUT/POST, so a
  request without one is not from a web page (curl, tests, scripts); it is let
  through: on loopback a local process could write the files itself, and
  beyond loopback it needs the token anyway.
* **Content type**: a state-changing request (anything but GET/HEAD/OPTIONS)
  with a body must say ``Content-Type: application/json``; one without a body
  may omit it, but never say one of :data:`CROSS_SITE_TYPES`. A page of
  another site cannot send JSON without a CORS preflight, which these servers
  never grant.

Refusals are JSON ``{"error": MESSAGE}`` with status 403. Input limits:
:data:`MAX_BODY_BYTES` caps request bodies; :func:`loads_limited` parses a
request or message with the JSON limits of :mod:`sortsketch.limits` (depth
checked before parsing, so no ``RecursionError`` is reachable from a request;
no huge integers, no ``NaN``).
"""

from __future__ import annotations

import errno as errno_codes
import hmac
import ipaddress
import json
import logging
import os
import re
import secrets
import socket
from collections.abc import Awaitable, Callable
from typing import Any
from urllib.parse import urlsplit

from aiohttp import web
from aiohttp.http_exceptions import HttpProcessingError
from aiohttp.typedefs import Middleware

from sortsketch.errors import SortsketchError, UsageError
from sortsketch.limits import DECODER, MAX_JSON_DEPTH, JsonError, check_depth

TOKEN_HEADER = "X-Sortsketch-Token"
MAX_BODY_BYTES = 1024 * 1024
"""Largest request body either server reads (1 MiB); larger ones get a 413."""
SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
CROSS_SITE_TYPES = frozenset(
    {"text/plain", "application/x-www-form-urlencoded", "multipart/form-data"}
)
"""The content types a page of another site can send without a CORS preflight."""
_TOKEN_RE = re.compile(r"[A-Za-z0-9_~.-]{16,256}")

Handler = Callable[[web.Request], Awaitable[web.StreamResponse]]


class RequestRefusedError(SortsketchError):
    """A request refused by the access policy (HTTP 403)."""


class JsonRequestError(SortsketchError):
    """A JSON body or message that is malformed, too large or nested too deep (HTTP 400)."""


def is_loopback(host: str) -> bool:
    """``localhost`` or a loopback address (127.0.0.0/8, ::1)."""
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def check_bind(
    what: str, host: str, port: object, *, allow_remote: bool, token: str | None
) -> str | None:
    """Check where a server is asked to listen; return the token it must require.

    Args:
        what: the server's name for messages (``"review"``, ``"touchscreen"``).
        host, port: the address (port 0: any free port).
        allow_remote: the user's consent to listen beyond loopback.
        token: a token given by the user, or ``None``.

    Returns:
        ``token`` if given; a new random one if ``host`` is not loopback; else ``None``.

    Raises:
        UsageError: a port outside 0..65535, an empty host, a non-loopback host
            without ``allow_remote``, or a given token that is not 16-256
            URL-safe characters.
    """
    if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
        raise UsageError(f"{what}: port must be 0..65535, got {port!r}")
    if not host:
        raise UsageError(f"{what}: empty host")
    remote = not is_loopback(host)
    if remote and not allow_remote:
        raise UsageError(
            f"{what}: refusing to serve on {host} (not loopback) without --allow-remote"
        )
    if token is not None and not _TOKEN_RE.fullmatch(token):
        raise UsageError(f"{what}: a token is 16 to 256 characters of A-Z a-z 0-9 _ ~ . -")
    if remote and token is None:
        token = secrets.token_urlsafe(16)
    return token


def listen_error(what: str, host: str, port: int, error: OSError) -> SortsketchError:
    """A failed bind as one line: ``review: cannot listen on 127.0.0.1:8765: address in use``."""
    if isinstance(error, socket.gaierror) or error.errno is None:
        reason = error.strerror or str(error)
    elif error.errno == errno_codes.EADDRINUSE:
        reason = "the port is already in use"
    else:
        reason = os.strerror(error.errno)
    return SortsketchError(f"{what}: cannot listen on {host}:{port}: {reason}")


def loads_limited(
    data: bytes | str,
    what: str = "the request body",
    *,
    max_bytes: int = MAX_BODY_BYTES,
    max_depth: int = MAX_JSON_DEPTH,
) -> Any:
    """Parse a JSON request or message no larger than ``max_bytes``, within the limits
    of :mod:`sortsketch.limits` (depth scanned before parsing; numbers bounded).

    Raises:
        JsonRequestError: ``WHAT is larger than N bytes``, ``WHAT is not UTF-8``,
            ``WHAT: nested deeper than ...`` (or another limit), ``WHAT is not valid JSON``.
    """
    size = len(data) if isinstance(data, bytes) else len(data.encode("utf-8", "surrogatepass"))
    if size > max_bytes:
        raise JsonRequestError(f"{what} is larger than {max_bytes} bytes")
    if isinstance(data, bytes):
        try:
            text = data.decode("utf-8")
        except UnicodeDecodeError:
            raise JsonRequestError(f"{what} is not UTF-8") from None
    else:
        text = data
    try:
        check_depth(text, max_depth)
        return DECODER.decode(text)
    except json.JSONDecodeError:
        raise JsonRequestError(f"{what} is not valid JSON") from None
    except JsonError as e:  # a limit: depth, an integer's digits, a number's range, NaN
        raise JsonRequestError(f"{what}: {e.msg}") from None
    except RecursionError:  # not reachable after check_depth; kept as the last guard
        raise JsonRequestError(f"{what} is nested too deep") from None


def given_token(request: web.Request) -> str:
    """The token a request presents (header first, then ``?token=``), or ``""``."""
    return request.headers.get(TOKEN_HEADER) or request.query.get("token", "")


def token_ok(request: web.Request, token: str | None) -> bool:
    """Whether the request presents ``token`` (always true when there is none)."""
    if token is None:
        return True
    return hmac.compare_digest(given_token(request).encode(), token.encode())


def own_origin(request: web.Request) -> str:
    """The origin a page served by this request's server has: ``scheme://host:port``."""
    return f"{request.scheme}://{request.host}".lower()


def _hostname(host: str) -> str:
    """The name in a ``Host`` header (``"[::1]:8765"`` -> ``"::1"``); ``""`` if malformed."""
    try:
        return urlsplit(f"//{host}").hostname or ""
    except ValueError:
        return ""


def check_request(request: web.Request, token: str | None) -> None:
    """Apply the policy of the module docstring to one request (websocket handshakes too).

    Raises:
        RequestRefusedError: with the reason, for a 403.
    """
    if not token_ok(request, token):
        raise RequestRefusedError(
            "missing or wrong access token (?token=... from the URL printed at start)"
        )
    if token is None and not is_loopback(_hostname(request.host)):
        raise RequestRefusedError(f"unexpected Host {request.host[:100]!r} for a loopback server")
    origin = request.headers.get("Origin")
    if origin is not None and origin.lower() != own_origin(request):
        raise RequestRefusedError(f"cross-origin request refused (Origin {origin[:100]!r})")
    site = request.headers.get("Sec-Fetch-Site")
    if site is not None and site not in ("same-origin", "none"):
        raise RequestRefusedError(f"cross-site request refused (Sec-Fetch-Site {site[:40]!r})")
    if request.method not in SAFE_METHODS:
        kind = request.content_type if "Content-Type" in request.headers else None
        empty = request.content_length == 0 or not request.body_exists
        if (kind != "application/json" and not empty) or kind in CROSS_SITE_TYPES:
            raise RequestRefusedError(
                f"{request.method} requests must send Content-Type: application/json"
            )


def refusal(status: int, message: str) -> web.Response:
    """The JSON error answer both servers give."""
    return web.json_response({"error": message}, status=status)


def guard_middleware(
    token: str | None,
    max_body: int = MAX_BODY_BYTES,
    log: logging.Logger | None = None,
    what: str = "server",
) -> Middleware:
    """An aiohttp middleware applying :func:`check_request` before every handler (routes
    and unknown URLs alike), and refusing bodies over ``max_body`` bytes from their
    ``Content-Length``, before reading them; ``log``, if given, gets one line per refusal
    (``WHAT: refused GET /ws from 127.0.0.1: REASON``)."""

    @web.middleware
    async def guard(request: web.Request, handler: Handler) -> web.StreamResponse:
        try:
            check_request(request, token)
        except RequestRefusedError as e:
            if log is not None:
                log.warning("%s: refused %s %s from %s: %s", what, request.method,
                            request.path[:100], request.remote, e)
            return refusal(403, str(e))
        if (request.content_length or 0) > max_body:
            return refusal(413, f"the request body is larger than {max_body} bytes")
        return await handler(request)

    return guard


def page_with_token(html: str, token: str | None, assets: list[str]) -> str:
    """A page whose ``src="ASSET"``/``href="ASSET"`` links carry ``?token=``, so its
    scripts and styles load from a server that requires the token on every route."""
    if token is None:
        return html
    for name in assets:
        for attr in ("src", "href"):
            html = html.replace(f'{attr}="{name}"', f'{attr}="{name}?token={token}"')
    return html


SECURITY_HEADERS = {
    "X-Content-Type-Options": "nosniff",
    "X-Frame-Options": "DENY",
    "Content-Security-Policy": "frame-ancestors 'none'",
    "Referrer-Policy": "no-referrer",
}
"""Sent with every answer: no framing by other sites (no clickjacked "Save"), no
content sniffing, and the token in a URL never leaves in a ``Referer``."""


def secure_headers(app: web.Application) -> None:
    """Add :data:`SECURITY_HEADERS` to every response of ``app``, errors included."""

    async def add(_request: web.Request, response: web.StreamResponse) -> None:
        for name, value in SECURITY_HEADERS.items():
            response.headers.setdefault(name, value)

    app.on_response_prepare.append(add)


class _OneLineProtocolErrors(logging.Filter):
    """Turns aiohttp's log of a malformed HTTP request (bad request line, header too
    long, bad ``Content-Length``), a traceback of its parser, into one warning line."""

    def filter(self, record: logging.LogRecord) -> bool:
        exc = record.exc_info[1] if record.exc_info else None
        if isinstance(exc, HttpProcessingError):
            reason = (exc.message or type(exc).__name__).strip().splitlines()[0][:120]
            peer = record.args[0] if isinstance(record.args, tuple) and record.args else "?"
            record.msg, record.args = "refused a malformed HTTP request from %s: %s", (peer, reason)
            record.exc_info, record.exc_text = None, None
            record.levelno, record.levelname = logging.WARNING, "WARNING"
        return True


_ONE_LINE = _OneLineProtocolErrors()


def quiet_protocol_errors() -> None:
    """Log malformed HTTP requests to our servers in one line, never with a traceback
    (aiohttp answers them 400 before any route runs). Idempotent."""
    logger = logging.getLogger("aiohttp.server")
    if _ONE_LINE not in logger.filters:
        logger.addFilter(_ONE_LINE)
