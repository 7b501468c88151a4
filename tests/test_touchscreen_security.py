"""The face page server against hostile pages and messages: the token on every route,
the websocket's Origin and Host checks, a second address (127.0.0.2) against a
server on 0.0.0.0, a corpus of hostile websocket messages (each ignored with one
logged line, the connection kept), an oversized one (the socket closed cleanly),
and busy or invalid ports as one line, exit 2, for ``run`` and ``session --realtime``.
"""

from __future__ import annotations

import json
import logging
import socket
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import aiohttp
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from reactivex import Subject

from sortsketch.cli import main
from sortsketch.drivers.touchscreen import MAX_MESSAGE_BYTES, make_touchscreen_driver
from sortsketch.errors import SortsketchError, UsageError
from sortsketch.limits import MAX_JSON_DEPTH

TOKEN = "face-0123456789abcdef"
NO_TOKEN = "missing or wrong access token (?token=... from the URL printed at start)"
SCREEN = {"show": "Story time", "buttons": ["Go back", "Next"], "state": "read"}


def face(host: str = "127.0.0.1", port: int = 0, token: str | None = None,
         allow_remote: bool = False) -> tuple[Any, Subject[dict[str, Any]], list[str]]:
    """A touchscreen source showing ``SCREEN``, and the taps it emits."""
    sink: Subject[dict[str, Any]] = Subject()
    source = make_touchscreen_driver(
        ["goBackTapped", "nextTapped"], host, port, allow_remote=allow_remote, token=token
    )(sink)
    taps: list[str] = []
    for name, stream in source.streams().items():
        stream.subscribe(lambda _v, name=name: taps.append(name))
    sink.on_next(SCREEN)
    return source, sink, taps


@pytest.mark.parametrize("path", ["/", "/face.js", "/face.css", "/ws", "/nope"])
@pytest.mark.parametrize("query", ["", "?token=", "?token=face-0123456789abcdeX"])
async def test_every_route_of_a_token_server_refuses_a_missing_or_wrong_token(
    aiohttp_client: Any, path: str, query: str
) -> None:
    source, _, _ = face(token=TOKEN)
    client = await aiohttp_client(source.app)
    resp = await client.get(path + query)
    assert (resp.status, await resp.json()) == (403, {"error": NO_TOKEN})


async def test_the_page_passes_its_token_to_its_script_style_and_websocket(
    aiohttp_client: Any,
) -> None:
    source, _, taps = face(token=TOKEN)
    client = await aiohttp_client(source.app)
    html = await (await client.get(f"/?token={TOKEN}")).text()
    assert f'src="face.js?token={TOKEN}"' in html and f'href="face.css?token={TOKEN}"' in html
    for asset in ("face.js", "face.css"):
        assert (await client.get(f"/{asset}?token={TOKEN}")).status == 200
    async with client.ws_connect(f"/ws?token={TOKEN}") as ws:
        assert (await ws.receive_json())["show"] == "Story time"
        await ws.send_json({"type": "tap", "label": "Next"})
    assert taps == ["nextTapped"]


@pytest.mark.parametrize(
    ("headers", "error"),
    [
        ({"Origin": "http://evil.example"},
         "cross-origin request refused (Origin 'http://evil.example')"),
        ({"Origin": "null"}, "cross-origin request refused (Origin 'null')"),
        ({"Origin": "http://127.0.0.1:1"}, "cross-origin request refused (Origin 'http://127.0.0.1:1')"),
        ({"Host": "evil.example:8080", "Origin": "http://evil.example:8080"},
         "unexpected Host 'evil.example:8080' for a loopback server"),
    ],
)
async def test_a_websocket_from_another_origin_or_a_rebound_name_is_refused(
    aiohttp_client: Any, caplog: Any, headers: dict[str, str], error: str
) -> None:
    source, _, taps = face()
    client = await aiohttp_client(source.app)
    with pytest.raises(aiohttp.WSServerHandshakeError) as refused:
        await client.ws_connect("/ws", headers=headers)
    assert refused.value.status == 403
    assert f"touchscreen: refused GET /ws from 127.0.0.1: {error}" in caplog.text
    page = await client.get("/", headers=headers)
    assert (page.status, await page.json()) == (403, {"error": error})
    assert taps == []


async def test_a_websocket_from_the_page_s_own_origin_is_accepted(aiohttp_client: Any) -> None:
    source, _, taps = face()
    client = await aiohttp_client(source.app)
    origin = str(client.make_url("")).rstrip("/")
    async with client.ws_connect("/ws", headers={"Origin": origin}) as ws:
        await ws.receive_json()
        await ws.send_json({"type": "tap", "label": "Go back"})
    assert taps == ["goBackTapped"]


async def test_from_another_address_a_server_on_all_addresses_needs_the_token() -> None:
    source, _, taps = face("0.0.0.0", allow_remote=True)
    await source.start()
    try:
        assert source.token and source.url.endswith(f"/?token={source.token}")
        base = f"http://127.0.0.1:{source.port}"
        connector = aiohttp.TCPConnector(local_addr=("127.0.0.2", 0))
        async with aiohttp.ClientSession(connector=connector) as http:
            for path in ("/", "/face.js", "/face.css"):
                async with http.get(base + path) as resp:
                    assert resp.status == 403
            with pytest.raises(aiohttp.WSServerHandshakeError):
                await http.ws_connect(base.replace("http", "ws") + "/ws")
            async with http.get(f"{base}/?token={source.token}") as resp:
                assert resp.status == 200
            url = base.replace("http", "ws") + f"/ws?token={source.token}"
            async with http.ws_connect(url) as ws:
                await ws.receive_json()
                await ws.send_json({"type": "tap", "label": "Next"})
    finally:
        await source.stop()
        source.dispose()
    assert taps == ["nextTapped"]


# message -> the warning logged (the whole line after "touchscreen: ")
HOSTILE_MESSAGES = [
    ("[" * 2000 + "]" * 2000,
     f"ignored a message (the message: nested deeper than {MAX_JSON_DEPTH} levels of arrays "
     "and objects): "
     + repr("[" * 2000)[:80]),
    ('{"type": "tap", "label": ' + "[" * 100 + "]" * 100 + "}",
     f"ignored a message (the message: nested deeper than {MAX_JSON_DEPTH} levels of arrays "
     "and objects): "
     + repr('{"type": "tap", "label": ' + "[" * 100)[:80]),
    ("not json", "ignored a message (the message is not valid JSON): 'not json'"),
    ('{"type": "tap", "label": "Go back"', "ignored a message (the message is not valid JSON): "
     + repr('{"type": "tap", "label": "Go back"')),
    ('[{"type": "tap"}]', "ignored a message that is not a tap: '[{\"type\": \"tap\"}]'"),
    ('{"type": "tap", "label": "Delete everything"}',
     "ignored a tap on a button not shown: 'Delete everything'"),
    ('{"type": "tap", "label": {"x": 1}}', "ignored a tap on a button not shown: {'x': 1}"),
]


async def test_hostile_messages_are_ignored_with_one_logged_line_and_the_socket_kept(
    aiohttp_client: Any, caplog: Any
) -> None:
    source, _, taps = face()
    client = await aiohttp_client(source.app)
    caplog.set_level(logging.WARNING, logger="sortsketch.drivers.touchscreen")
    async with client.ws_connect("/ws") as ws:
        await ws.receive_json()
        for text, _ in HOSTILE_MESSAGES:
            await ws.send_str(text)
        await ws.send_bytes(b"\x00" * 10)
        await ws.send_json({"type": "tap", "label": "Next"})  # still connected, still heard
    assert taps == ["nextTapped"]
    lines = [r.getMessage() for r in caplog.records]
    expected = [f"touchscreen: {line}" for _, line in HOSTILE_MESSAGES]
    assert lines == [*expected, "touchscreen: ignored a binary message"]
    assert "Traceback" not in caplog.text


async def test_an_oversized_message_closes_that_socket_cleanly_and_the_page_can_reconnect(
    aiohttp_client: Any, caplog: Any
) -> None:
    source, _, taps = face()
    client = await aiohttp_client(source.app)
    ws = await client.ws_connect("/ws")
    await ws.receive_json()
    await ws.send_str('{"type": "tap", "label": "' + "x" * MAX_MESSAGE_BYTES + '"}')
    closed = await ws.receive()
    assert closed.type in (aiohttp.WSMsgType.CLOSE, aiohttp.WSMsgType.CLOSED)
    assert ws.close_code == 1009  # "message too big"
    await ws.close()
    warnings = [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING]
    assert len(warnings) == 1 and warnings[0].startswith("touchscreen: closed a socket: ")
    assert "Traceback" not in caplog.text
    async with client.ws_connect("/ws") as again:
        await again.receive_json()
        await again.send_json({"type": "tap", "label": "Next"})
    assert taps == ["nextTapped"]


# -- ports --------------------------------------------------------------------------


@pytest.fixture
def busy_port() -> Iterator[int]:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        yield int(s.getsockname()[1])


async def test_start_on_a_busy_port_is_one_clear_error(busy_port: int) -> None:
    source, _, _ = face(port=busy_port)
    with pytest.raises(SortsketchError) as err:
        await source.start()
    assert str(err.value) == (
        f"touchscreen: cannot listen on 127.0.0.1:{busy_port}: the port is already in use"
    )
    source.dispose()


@pytest.mark.parametrize(
    ("port", "message"),
    [(99999, "touchscreen: port must be 0..65535, got 99999"),
     (-1, "touchscreen: port must be 0..65535, got -1"),
     (True, "touchscreen: port must be 0..65535, got True")],
)
def test_an_invalid_port_is_refused_when_the_driver_is_made(port: Any, message: str) -> None:
    with pytest.raises(UsageError) as err:
        make_touchscreen_driver([], "127.0.0.1", port)
    assert str(err.value) == message


@pytest.mark.parametrize(
    "command",
    [
        ["run", "neck", "--record", "off", "--duration", "5"],
        ["session", "neck", "--realtime", "--iterations", "1", "--duration", "5"],
    ],
)
@pytest.mark.parametrize("screen", ["BUSY", "99999", "-1"])
def test_run_and_session_on_a_busy_or_invalid_screen_port_end_with_one_line_and_status_2(
    tmp_path: Path, capsys: Any, busy_port: int, command: list[str], screen: str
) -> None:
    port = str(busy_port) if screen == "BUSY" else screen
    flags = ["--screen", f"127.0.0.1:{port}"]
    if command[0] == "session":
        flags += ["--record", str(tmp_path)]
    assert main([*command, *flags]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    last = err.rstrip("\n").split("\n")[-1].split("\r")[-1].strip()
    if screen == "BUSY":
        assert last == (f"sortsketch: error: touchscreen: cannot listen on 127.0.0.1:{port}: "
                        "the port is already in use")
    elif screen == "99999":
        assert last == "sortsketch: error: touchscreen: port must be 0..65535, got 99999"
    else:
        assert last == "sortsketch: error: --screen must be HOST:PORT, got '127.0.0.1:-1'"
    assert list(tmp_path.iterdir()) == []  # no recording stub was left


MESSAGES = st.one_of(
    st.text(max_size=200),
    st.recursive(
        st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=10),
        lambda inner: st.lists(inner, max_size=4)
        | st.dictionaries(st.sampled_from(["type", "label", "x"]) | st.text(max_size=4), inner,
                          max_size=4),
        max_leaves=10,
    ).map(json.dumps),
    st.integers(0, 3000).map(lambda d: "[" * d + "]" * d),
    st.integers(0, 3000).map(lambda d: '{"a":' * d + "1" + "}" * d),
)


def reference_taps(text: str) -> list[str]:
    """The taps a message should cause: a JSON object of type "tap" on a shown label."""
    try:
        message = json.loads(text)
    except (ValueError, RecursionError):
        return []
    if not isinstance(message, dict) or message.get("type") != "tap":
        return []
    names = {"Go back": "goBackTapped", "Next": "nextTapped"}
    label = message.get("label")
    return [names[label]] if isinstance(label, str) and label in names else []


@settings(max_examples=300, deadline=None, suppress_health_check=list(HealthCheck))
@given(MESSAGES, st.sampled_from([None, "Go back", "Next"]))
def test_any_message_from_a_page_is_handled_without_raising_and_only_a_shown_tap_taps(
    text: str, label: str | None
) -> None:
    source, _, taps = face()
    source.receive(text)
    assert taps == reference_taps(text)
    if label is not None:
        source.receive(json.dumps({"type": "tap", "label": label}))
        tapped = {"Go back": "goBackTapped", "Next": "nextTapped"}[label]
        assert taps == [*reference_taps(text), tapped]  # the page is still heard
    source.dispose()
