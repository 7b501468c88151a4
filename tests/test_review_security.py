"""The review server against hostile requests: a corpus (request -> exact status and
JSON error), a second address on loopback (127.0.0.2) against a server bound to
0.0.0.0, and a hypothesis fuzz of every route.

Corpus rows are ``(request, status, error)``; ``error`` is the whole message,
``None`` for a 2xx answer. ``ORIGIN`` and ``HOST`` in a header stand for the test
server's own origin and ``Host``.
"""

from __future__ import annotations

import asyncio
import http.client
import json
import time
from pathlib import Path
from typing import Any
from urllib.parse import quote

import aiohttp
import pytest
from browser import free_port, serve_in_thread
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_review_api import write_neck_recording

from sortsketch.limits import MAX_JSON_DEPTH, JsonLimitError, parse_json
from sortsketch.netguard import MAX_BODY_BYTES, TOKEN_HEADER
from sortsketch.review.api import ReviewSession
from sortsketch.review.server import MAX_CORRECTIONS, make_app, serve_until_stopped

TOKEN = "tok-0123456789abcdef"
JSON = {"Content-Type": "application/json"}
NO_TOKEN = "missing or wrong access token (?token=... from the URL printed at start)"
NOT_JSON_TYPE = "{} requests must send Content-Type: application/json"
CORRECTION = {"from_ms": 0, "to_ms": 1000, "state": "left1"}


@pytest.fixture
def folder(tmp_path: Path) -> Path:
    recs = tmp_path / "recs"
    recs.mkdir()
    write_neck_recording(recs / "a.jsonl")
    write_neck_recording(recs / "b.jsonl", back_tap_ms=3800)
    (tmp_path / "outside.txt").write_text("not served\n")
    return recs


def session_of(folder: Path) -> ReviewSession:
    session = ReviewSession([folder])
    session.setup()
    return session


@pytest.fixture
async def open_client(folder: Path, aiohttp_client: Any) -> Any:
    """A loopback server without a token (the default)."""
    return await aiohttp_client(make_app(session_of(folder)))


@pytest.fixture
async def token_client(folder: Path, aiohttp_client: Any) -> Any:
    """A server requiring the token (as every server bound beyond loopback does)."""
    return await aiohttp_client(make_app(session_of(folder), TOKEN))


ROUTES = [
    ("GET", "/"),
    ("GET", "/review.js"),
    ("GET", "/review.css"),
    ("GET", "/api/recordings"),
    ("GET", "/api/recordings/a.jsonl"),
    ("GET", "/api/recordings/a.jsonl/ticks/3"),
    ("GET", "/api/recordings/a.jsonl/corrections"),
    ("PUT", "/api/recordings/a.jsonl/corrections"),
    ("POST", "/api/repair"),
    ("POST", "/api/repair/save"),
    ("GET", "/api/diagram"),
    ("GET", "/no/such/route"),
]


@pytest.mark.parametrize(("method", "path"), ROUTES)
@pytest.mark.parametrize(
    "given", [None, "?token=wrong-but-long-enough", "header:" + TOKEN[:-1] + "x", "?token="]
)
async def test_every_route_refuses_a_missing_or_wrong_token(
    token_client: Any, folder: Path, method: str, path: str, given: str | None
) -> None:
    headers = dict(JSON)
    if given is not None and given.startswith("header:"):
        headers[TOKEN_HEADER] = given.removeprefix("header:")
    elif given is not None:
        path += given
    before = sorted(p.name for p in folder.iterdir())
    resp = await token_client.request(method, path, headers=headers, json=[CORRECTION])
    assert (resp.status, await resp.json()) == (403, {"error": NO_TOKEN})
    assert sorted(p.name for p in folder.iterdir()) == before


@pytest.mark.parametrize(("method", "path"), ROUTES[:7])
async def test_every_page_and_read_answers_with_the_token_in_the_url_or_the_header(
    token_client: Any, method: str, path: str
) -> None:
    assert (await token_client.request(method, f"{path}?token={TOKEN}")).status == 200
    assert (await token_client.request(method, path, headers={TOKEN_HEADER: TOKEN})).status == 200


async def test_the_page_served_with_a_token_passes_it_to_its_script_and_style(
    token_client: Any,
) -> None:
    html = await (await token_client.get(f"/?token={TOKEN}")).text()
    assert f'src="review.js?token={TOKEN}"' in html
    assert f'href="review.css?token={TOKEN}"' in html


async def test_changes_with_the_token_and_no_origin_are_accepted(
    token_client: Any, folder: Path
) -> None:
    resp = await token_client.put(
        "/api/recordings/a.jsonl/corrections", json=[CORRECTION], headers={TOKEN_HEADER: TOKEN}
    )
    assert resp.status == 200
    assert (folder / "a.corrections.json").exists()


def limit_message(text: str) -> str:
    """What :mod:`sortsketch.limits` says of JSON beyond its number limits (the server
    prefixes it with "the request body: ")."""
    with pytest.raises(JsonLimitError) as err:
        parse_json(text)
    return err.value.msg


# (method, path, headers, body, status, error). Bodies: bytes are sent as they are,
# anything else as JSON.
DEEP = b"[" * 2000 + b"]" * 2000
CORPUS: list[tuple[str, str, dict[str, str], Any, int, str | None]] = [
    # cross-site: the text/plain POST from another origin, and its variants
    ("POST", "/api/repair/save", {"Content-Type": "text/plain", "Origin": "http://evil.example"},
     b"{}", 403, "cross-origin request refused (Origin 'http://evil.example')"),
    ("POST", "/api/repair/save", {"Content-Type": "text/plain"}, b"{}", 403,
     NOT_JSON_TYPE.format("POST")),
    ("POST", "/api/repair/save", {"Content-Type": "text/plain"}, b"", 403,
     NOT_JSON_TYPE.format("POST")),
    ("PUT", "/api/recordings/a.jsonl/corrections",
     {"Content-Type": "application/x-www-form-urlencoded"}, b"a=1", 403,
     NOT_JSON_TYPE.format("PUT")),
    ("PUT", "/api/recordings/a.jsonl/corrections", {"Content-Type": "multipart/form-data"},
     b"--x", 403, NOT_JSON_TYPE.format("PUT")),
    ("PUT", "/api/recordings/a.jsonl/corrections", {"Content-Type": "application/octet-stream"},
     b"[]", 403, NOT_JSON_TYPE.format("PUT")),
    ("POST", "/api/repair", {**JSON, "Origin": "http://evil.example"},
     {"recordings": ["a.jsonl"]}, 403, "cross-origin request refused (Origin 'http://evil.example')"),
    ("POST", "/api/repair", {**JSON, "Origin": "null"}, {"recordings": ["a.jsonl"]}, 403,
     "cross-origin request refused (Origin 'null')"),
    ("GET", "/api/recordings", {"Origin": "http://127.0.0.1.evil.example"}, None, 403,
     "cross-origin request refused (Origin 'http://127.0.0.1.evil.example')"),
    ("POST", "/api/repair/save", {**JSON, "Origin": "ORIGIN", "Sec-Fetch-Site": "cross-site"},
     {}, 403, "cross-site request refused (Sec-Fetch-Site 'cross-site')"),
    ("GET", "/api/recordings/a.jsonl", {"Sec-Fetch-Site": "same-site"}, None, 403,
     "cross-site request refused (Sec-Fetch-Site 'same-site')"),
    # DNS rebinding: a page of evil.example resolved to 127.0.0.1 is same-origin with itself
    ("GET", "/api/recordings", {"Host": "evil.example:8765", "Origin": "http://evil.example:8765"},
     None, 403, "unexpected Host 'evil.example:8765' for a loopback server"),
    ("GET", "/", {"Host": "evil.example"}, None, 403,
     "unexpected Host 'evil.example' for a loopback server"),
    # same-origin changes from the page are accepted
    ("PUT", "/api/recordings/a.jsonl/corrections", {**JSON, "Origin": "ORIGIN"}, [CORRECTION],
     200, None),
    ("POST", "/api/repair/save", {"Origin": "ORIGIN", "Sec-Fetch-Site": "same-origin"}, b"",
     400, "nothing to save: run Repair first"),
    ("GET", "/api/recordings", {"Host": "localhost:8765"}, None, 200, None),
    ("GET", "/api/recordings", {"Host": "[::1]:8765"}, None, 200, None),
    ("GET", "/api/recordings", {"Host": "[::1"}, None, 403,
     "unexpected Host '[::1' for a loopback server"),
    ("GET", "/api/recordings", {"Host": "127.0.0.1.nip.io"}, None, 403,
     "unexpected Host '127.0.0.1.nip.io' for a loopback server"),
    # limits
    ("PUT", "/api/recordings/a.jsonl/corrections", JSON, b"[" + b" " * MAX_BODY_BYTES + b"]",
     413, f"the request body is larger than {MAX_BODY_BYTES} bytes"),
    ("PUT", "/api/recordings/a.jsonl/corrections", JSON, DEEP, 400,
     f"the request body: nested deeper than {MAX_JSON_DEPTH} levels of arrays and objects"),
    ("POST", "/api/repair", JSON, b'{"recordings": ' + DEEP + b"}", 400,
     f"the request body: nested deeper than {MAX_JSON_DEPTH} levels of arrays and objects"),
    ("PUT", "/api/recordings/a.jsonl/corrections", JSON, [CORRECTION] * (MAX_CORRECTIONS + 1),
     400, f"at most {MAX_CORRECTIONS} corrections per recording, got {MAX_CORRECTIONS + 1}"),
    ("PUT", "/api/recordings/a.jsonl/corrections", JSON, b"[{", 400,
     "the request body is not valid JSON"),
    ("PUT", "/api/recordings/a.jsonl/corrections", JSON, b"\xff\xfe[]", 400,
     "the request body is not UTF-8"),
    ("PUT", "/api/recordings/a.jsonl/corrections", JSON, b"[NaN]", 400,
     "the request body: " + limit_message("[NaN]")),
    ("PUT", "/api/recordings/a.jsonl/corrections", JSON, b"[" + b"9" * 5000 + b"]", 400,
     "the request body: " + limit_message("[" + "9" * 5000 + "]")),
    ("POST", "/api/repair", JSON, b'{"recordings": ["a.jsonl"], "method": 1e999}', 400,
     "the request body: " + limit_message('{"method": 1e999}')),
    ("POST", "/api/repair", JSON, {"recordings": ["a.jsonl", "a.jsonl"]}, 400,
     "recordings: each recording may be named once"),
    ("GET", "/api/recordings/a.jsonl?max_points=" + "9" * 5000, {}, None, 400,
     "max_points must be an integer, not '" + "9" * 40 + "'"),
    # names that are not the session's, path-like ones included
    ("GET", "/api/recordings/nope.jsonl", {}, None, 404,
     "no recording named 'nope.jsonl' in this review session"),
    ("GET", "/api/recordings/..%2Fx", {}, None, 404,
     "no recording named '../x' in this review session"),
    ("GET", "/api/recordings/%2Fetc%2Fpasswd", {}, None, 404,
     "no recording named '/etc/passwd' in this review session"),
    ("GET", "/api/recordings/%2e%2e/ticks/0", {}, None, 404, "no such page or API route"),
    ("GET", "/api/recordings/%2e%2e", {}, None, 404, "no such page or API route"),
    ("GET", "/api/recordings/%252e%252e", {}, None, 404,
     "no recording named '%2e%2e' in this review session"),
    ("PUT", "/api/recordings/..%2F..%2Foutside.txt/corrections", JSON, [CORRECTION], 404,
     "no recording named '../../outside.txt' in this review session"),
    ("POST", "/api/repair", JSON, {"recordings": ["/etc/passwd"]}, 404,
     "no recording named '/etc/passwd' in this review session"),
    # no CORS preflight is ever granted
    ("OPTIONS", "/api/repair", {"Origin": "http://evil.example",
                                "Access-Control-Request-Method": "POST"}, None, 403,
     "cross-origin request refused (Origin 'http://evil.example')"),
    ("OPTIONS", "/api/repair", {}, None, 405, "OPTIONS is not allowed on /api/repair"),
    ("DELETE", "/api/recordings/a.jsonl/corrections", JSON, None, 405,
     "DELETE is not allowed on /api/recordings/a.jsonl/corrections"),
]


@pytest.mark.parametrize(
    ("method", "path", "headers", "body", "status", "error"),
    CORPUS,
    ids=[f"{i}-{row[0]}-{row[4]}" for i, row in enumerate(CORPUS)],
)
async def test_hostile_requests_get_their_status_and_error_and_write_nothing(
    open_client: Any, folder: Path, method: str, path: str, headers: dict[str, str],
    body: Any, status: int, error: str | None,
) -> None:
    origin = str(open_client.make_url("")).rstrip("/")
    headers = {k: origin if v == "ORIGIN" else v for k, v in headers.items()}
    data = body if isinstance(body, bytes) or body is None else json.dumps(body).encode()
    before = {p.name: p.read_bytes() for p in folder.iterdir()}
    resp = await open_client.request(method, path, headers=headers, data=data)
    assert resp.status == status
    assert resp.content_type == "application/json"
    answer = await resp.json()
    if error is not None:
        assert answer == {"error": error}
        assert {p.name: p.read_bytes() for p in folder.iterdir()} == before
    assert "Access-Control-Allow-Origin" not in resp.headers
    assert resp.headers["X-Frame-Options"] == "DENY"


async def test_a_chunked_body_without_a_length_is_cut_at_the_limit(open_client: Any) -> None:
    async def chunks() -> Any:
        for _ in range(3):
            yield b" " * (MAX_BODY_BYTES // 2)

    resp = await open_client.put(
        "/api/recordings/a.jsonl/corrections", data=chunks(), headers=JSON
    )
    assert resp.status == 413
    assert await resp.json() == {"error": f"the request body is larger than {MAX_BODY_BYTES} bytes"}


# -- a second address --------------------------------------------------------------


async def serve_on(host: str, app: Any) -> tuple[asyncio.Event, asyncio.Task[None], int]:
    """Start ``serve_until_stopped`` on a free port; return its stop event, task and port."""
    stop, bound = asyncio.Event(), asyncio.get_running_loop().create_future()
    port = free_port()
    task = asyncio.create_task(serve_until_stopped(app, host, port, bound.set_result, stop))
    await asyncio.wait_for(bound, 10)
    return stop, task, port


async def test_from_another_address_a_server_bound_to_all_needs_the_token(folder: Path) -> None:
    stop, task, port = await serve_on("0.0.0.0", make_app(session_of(folder), TOKEN))
    url = f"http://127.0.0.1:{port}"
    try:
        connector = aiohttp.TCPConnector(local_addr=("127.0.0.2", 0))
        async with aiohttp.ClientSession(connector=connector) as http:
            for method, path in ROUTES:
                async with http.request(method, url + path, json=[CORRECTION]) as resp:
                    assert (resp.status, await resp.json()) == (403, {"error": NO_TOKEN}), path
            async with http.put(url + "/api/recordings/a.jsonl/corrections", json=[CORRECTION],
                                headers={TOKEN_HEADER: TOKEN, "Origin": "http://evil.example"}
                                ) as resp:
                assert resp.status == 403
            assert not (folder / "a.corrections.json").exists()
            async with http.put(url + "/api/recordings/a.jsonl/corrections", json=[CORRECTION],
                                headers={TOKEN_HEADER: TOKEN}) as resp:
                assert resp.status == 200
            assert (folder / "a.corrections.json").exists()
    finally:
        stop.set()
        await asyncio.wait_for(task, 5)


async def test_the_default_loopback_server_is_not_reachable_at_another_address(
    folder: Path,
) -> None:
    stop, task, port = await serve_on("127.0.0.1", make_app(session_of(folder)))
    try:
        async with aiohttp.ClientSession() as http:
            async with http.get(f"http://127.0.0.1:{port}/api/recordings") as resp:
                assert resp.status == 200
            with pytest.raises(aiohttp.ClientConnectionError):
                await http.get(f"http://127.0.0.2:{port}/api/recordings")
    finally:
        stop.set()
        await asyncio.wait_for(task, 5)


# -- fuzz --------------------------------------------------------------------------

JSON_VALUES = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner,
                                                                max_size=4),
    max_leaves=12,
)
CORRECTION_LIKE = st.lists(
    st.fixed_dictionaries(
        {"from_ms": st.floats(allow_nan=False) | st.integers(), "to_ms": st.floats() | st.text(),
         "state": st.sampled_from(["left1", "right1", "done", "", "x"])}
    ),
    max_size=5,
)
REPAIR_LIKE = st.fixed_dictionaries(
    {"recordings": st.lists(st.sampled_from(["a.jsonl", "b.jsonl", "../a.jsonl", "c"]),
                            max_size=3),
     "method": st.sampled_from(["bayes", "search", "", "x"]) | JSON_VALUES},
)
NAMES = st.sampled_from(
    ["a.jsonl", "b.jsonl", "../outside.txt", "/etc/passwd", "%2e%2e", "..", ".", "a.jsonl/../b"]
) | st.text(min_size=1, max_size=12)
RAW = st.sampled_from([b"", b"[", b"{\"a\":", b"nul", b"\x00\xff", b"[" * 40 + b"]" * 40,
                       b"1e999", b"NaN", b"-" + b"9" * 5000])


@st.composite
def requests(draw: Any) -> tuple[str, str, bytes, dict[str, str]]:
    name = quote(draw(NAMES), safe="")
    route = draw(st.sampled_from([
        ("GET", "/api/recordings"),
        ("GET", f"/api/recordings/{name}"),
        ("GET", f"/api/recordings/{name}?max_points={quote(draw(st.text(max_size=6)), safe='')}"),
        ("GET", f"/api/recordings/{name}/ticks/{quote(draw(st.text(max_size=6)), safe='')}"),
        ("GET", f"/api/recordings/{name}/ticks/{draw(st.integers(-5, 200))}"),
        ("GET", f"/api/recordings/{name}/corrections"),
        ("PUT", f"/api/recordings/{name}/corrections"),
        ("POST", "/api/repair"),
        ("POST", "/api/repair/save"),
        ("GET", f"/{name}"),
    ]))
    body = draw(st.one_of(
        JSON_VALUES.map(lambda v: json.dumps(v).encode()),
        CORRECTION_LIKE.map(lambda v: json.dumps(v).encode()),
        REPAIR_LIKE.map(lambda v: json.dumps(v).encode()),
        RAW,
    ))
    headers = {}
    kind = draw(st.sampled_from(["application/json", "application/json", "text/plain", None,
                                 "application/octet-stream", "application/json; charset=utf-8"]))
    if kind is not None:
        headers["Content-Type"] = kind
    origin = draw(st.sampled_from([None, None, "OWN", "http://evil.example", "null"]))
    if origin is not None:
        headers["Origin"] = origin
    return route[0], route[1], body, headers


def tree(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file()}


def test_fuzzed_requests_to_every_route_get_2xx_or_4xx_json_and_write_only_in_the_folder(
    folder: Path,
) -> None:
    root = folder.parent
    statuses: set[int] = set()

    @settings(max_examples=150, deadline=None, suppress_health_check=list(HealthCheck))
    @given(requests())
    def fuzz(request: tuple[str, str, bytes, dict[str, str]]) -> None:
        method, path, body, headers = request
        if headers.get("Origin") == "OWN":
            headers["Origin"] = f"http://{host}:{port}"
        outside = {k: v for k, v in tree(root).items() if not k.startswith("recs")}
        conn = http.client.HTTPConnection(host, port, timeout=30)
        started = time.monotonic()
        conn.request(method, path, body=body, headers=headers)
        resp = conn.getresponse()
        answer = resp.read()
        conn.close()
        assert time.monotonic() - started < 30
        statuses.add(resp.status)
        assert 200 <= resp.status < 300 or 400 <= resp.status < 500, (method, path, body, answer)
        page = resp.status < 400 and not path.startswith("/api")
        kind = "text/" if page else "application/json"
        assert resp.getheader("Content-Type", "").startswith(kind)
        if resp.status >= 400:
            assert set(json.loads(answer)) == {"error"}
        foreign = headers.get("Origin") not in (None, f"http://{host}:{port}")
        not_json = method != "GET" and bool(body) and not headers.get(
            "Content-Type", "").startswith("application/json")
        if foreign or not_json:
            assert resp.status == 403, (method, path, headers, answer)
        assert {k: v for k, v in tree(root).items() if not k.startswith("recs")} == outside
        written = {p.name for p in folder.iterdir()} - {"a.jsonl", "b.jsonl"}
        assert written <= {"a.corrections.json", "b.corrections.json", "neck.holes.json",
                           "neck.posterior.npz"}

    with serve_in_thread(make_app(session_of(folder))) as url:
        host, port_text = url.removeprefix("http://").split(":")
        port = int(port_text)
        fuzz()
    assert {200, 400, 403, 404} <= statuses, statuses  # the fuzz reached answers of every kind
