"""Touchscreen driver with aiohttp's test client: page, websocket pushes, taps, token,
and a real server stopped and started again on its port."""

from typing import Any

import aiohttp
import pytest
from aiohttp import WSMsgType
from reactivex import Subject

from sortsketch.drivers.touchscreen import make_touchscreen_driver, tap_input, tap_inputs
from sortsketch.errors import UsageError
from sortsketch.language import compile_source


def test_labels_become_lower_camel_tapped_inputs() -> None:
    assert tap_input("Go back") == "goBackTapped"
    assert tap_input("Next") == "nextTapped"


def test_tap_inputs_are_the_event_inputs_named_like_taps_feedback_or_not() -> None:
    program = compile_source(
        'program s; tick 100; states "idle";\n'
        "input goBackTapped: event; input speaking: bool; input doneTapped: event;\n"
        "input helloTapped: bool; output buttons: string; feedback goBackTapped: back;\n"
        'init { buttons("Go back"); }\n'
        "transition { }\n"
    )
    assert tap_inputs(program) == ["goBackTapped", "doneTapped"]


def test_binding_beyond_loopback_needs_the_flag() -> None:
    with pytest.raises(UsageError):
        make_touchscreen_driver(["nextTapped"], "0.0.0.0", 8080)


async def test_page_gets_screen_and_taps_become_events(aiohttp_client: Any) -> None:
    sink: Subject[dict[str, Any]] = Subject()
    source = make_touchscreen_driver(["goBackTapped", "nextTapped"])(sink)
    taps: list[str] = []
    for name, stream in source.streams().items():
        stream.subscribe(lambda _v, name=name: taps.append(name))
    client = await aiohttp_client(source.app)
    page = await client.get("/")
    assert page.status == 200 and 'id="message"' in await page.text()
    assert (await client.get("/face.js")).status == 200
    ws = await client.ws_connect("/ws")
    assert (await ws.receive_json())["type"] == "screen"
    sink.on_next({"show": "Story time", "buttons": ["Go back", "Next"], "state": "read"})
    pushed = await ws.receive_json()
    assert pushed == {"type": "screen", "show": "Story time", "buttons": ["Go back", "Next"],
                      "state": "read"}
    await ws.send_str("not json")
    await ws.send_json({"type": "tap", "label": "Elsewhere"})
    await ws.send_json({"type": "tap", "label": "Go back"})
    await ws.send_json({"type": "tap", "label": "Next"})
    await ws.close()
    assert taps == ["goBackTapped", "nextTapped"]
    source.dispose()


async def test_remote_binding_requires_the_token(aiohttp_client: Any) -> None:
    source = make_touchscreen_driver(["nextTapped"], "0.0.0.0", 8080, allow_remote=True)(Subject())
    assert source.token and f"token={source.token}" in source.url
    client = await aiohttp_client(source.app)
    assert (await client.get("/")).status == 403
    assert (await client.get(f"/?token={source.token}")).status == 200


async def test_the_server_restarts_on_the_same_port_and_a_new_socket_gets_the_last_screen(
) -> None:
    sink: Subject[dict[str, Any]] = Subject()
    source = make_touchscreen_driver(["nextTapped"], port=0)(sink)
    taps: list[bool] = []
    source.streams()["nextTapped"].subscribe(taps.append)
    await source.start()
    port = source.port
    assert port != 0 and source.url == f"http://127.0.0.1:{port}/"
    async with aiohttp.ClientSession() as http:
        ws = await http.ws_connect(f"ws://127.0.0.1:{port}/ws")
        await ws.receive_json()
        await source.stop()
        assert (await ws.receive()).type in (WSMsgType.CLOSE, WSMsgType.CLOSED)
        with pytest.raises(aiohttp.ClientConnectionError):
            await http.get(source.url)
        sink.on_next({"show": "While down", "buttons": ["Next"], "state": "wait"})
        await source.start()
        assert source.port == port
        assert (await http.get(source.url)).status == 200
        async with http.ws_connect(f"ws://127.0.0.1:{port}/ws") as again:
            assert await again.receive_json() == {
                "type": "screen", "show": "While down", "buttons": ["Next"], "state": "wait"
            }
            await again.send_json({"type": "tap", "label": "Next"})
        # Closing waited for the server's close frame, sent after it handled the tap.
    await source.stop()
    source.dispose()
    assert taps == [True]
