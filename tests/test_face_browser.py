"""The face page in Debian's headless chromium against a real running app.

The app is the runtime's ``run(main, drivers)`` of the ``neck`` sketch on a
real asyncio loop in a thread (:class:`LiveApp`): the touchscreen driver on a
free localhost port, the head held straight by a scripted camera at 10 Hz
(so only taps move the state), and the run's state stream probed from the app
side. Real waits are unavoidable here: a real browser talks to a real server.

=========================  ==============  ============================
step                       app state       page
=========================  ==============  ============================
page opens                 left1           "Tilt your head LEFT"
tap "Next"                 right1          "Tilt your head RIGHT"
server stops               right1          data-connected false
server starts again        right1          data-connected true, by itself
tap "Next"                 left2           "Tilt your head LEFT"
=========================  ==============  ============================
"""

from __future__ import annotations

import asyncio
import os
import shutil
import threading
from collections.abc import Coroutine, Iterator
from pathlib import Path
from typing import Any

import pytest
import reactivex
from browser import screenshot
from reactivex import Observable
from reactivex import operators as ops
from reactivex.scheduler.eventloop import AsyncIOScheduler

from sortsketch.drivers.touchscreen import TouchscreenSource, make_touchscreen_driver
from sortsketch.language import load
from sortsketch.runtime import make_main, make_time_driver, run
from sortsketch.runtime.run import Running

DOCS_SCREENSHOT = Path(__file__).resolve().parent.parent / "docs" / "screenshots" / "face.png"
WAIT_MS = 10_000


class StraightHead:
    """A scripted camera: the head tilt is 0 degrees, every 100 ms (never advances ``neck``)."""

    def __init__(self, scheduler: AsyncIOScheduler):
        self.scheduler = scheduler

    def streams(self) -> dict[str, Observable[float]]:
        head = reactivex.interval(0.1, scheduler=self.scheduler).pipe(ops.map(lambda _: 0.0))
        return {"headTiltAngle": head}


class LiveApp:
    """``neck`` running on its own asyncio loop in a thread, its face page on a free port."""

    def __init__(self) -> None:
        self.states: list[str] = []
        self.state_changed = threading.Condition()
        self.running: Running | None = None
        self.loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None

    @property
    def screen(self) -> TouchscreenSource:
        assert self.running is not None
        source: TouchscreenSource = self.running.sources["screen"]
        return source

    def call(self, coroutine: Coroutine[Any, Any, Any]) -> Any:
        """Run ``coroutine`` on the app's loop and wait for its result."""
        assert self.loop is not None
        return asyncio.run_coroutine_threadsafe(coroutine, self.loop).result(WAIT_MS / 1000)

    def start(self) -> str:
        """Start the loop, the run and the server; return the page's URL."""
        self.loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self.loop.run_forever, name="face-app", daemon=True)
        self._thread.start()
        self.call(self._start())
        return self.screen.url

    async def _start(self) -> None:
        program = load("neck")
        scheduler = AsyncIOScheduler(asyncio.get_running_loop())
        main = make_main(program)

        def with_probe(sources: dict[str, Any]) -> dict[str, Observable[Any]]:
            sinks = main(sources)
            sinks["state"].subscribe(self._on_state)
            return sinks

        self.running = run(with_probe, {
            "time": make_time_driver(scheduler),
            "camera": lambda _sink: StraightHead(scheduler),
            "screen": make_touchscreen_driver(["goBackTapped", "nextTapped"], port=0),
        })
        await self.screen.start()

    def _on_state(self, state: str) -> None:
        with self.state_changed:
            self.states.append(state)
            self.state_changed.notify_all()

    def wait_for_state(self, state: str) -> None:
        """Block until the app's state stream has emitted ``state`` (fail after 10 s)."""
        with self.state_changed:
            reached = self.state_changed.wait_for(lambda: state in self.states, WAIT_MS / 1000)
        assert reached, f"the app never reached {state!r}; its states: {self.states}"

    async def _stop(self) -> None:
        await self.screen.stop()
        assert self.running is not None
        self.running.dispose()

    def stop(self) -> None:
        """Stop the server and the run, then the loop."""
        assert self.loop is not None and self._thread is not None
        self.call(self._stop())
        self.loop.call_soon_threadsafe(self.loop.stop)
        self._thread.join(WAIT_MS / 1000)
        self.loop.close()


@pytest.fixture
def app() -> Iterator[LiveApp]:
    live = LiveApp()
    live.start()
    yield live
    live.stop()


def open_face(page: Any, url: str) -> None:
    page.set_viewport_size({"width": 800, "height": 480})
    page.goto(url)
    page.wait_for_selector("body[data-connected='true'][data-state='left1']", timeout=WAIT_MS)


def tap(page: Any, label: str) -> None:
    page.click(f"#buttons button[data-label='{label}']", timeout=WAIT_MS)


def test_a_tap_on_the_page_reaches_the_running_app_and_changes_its_state(
    browser_page: Any, app: LiveApp
) -> None:
    page = browser_page
    open_face(page, app.screen.url)
    assert page.locator("#message").inner_text() == "Tilt your head LEFT"
    assert page.locator("#buttons button").all_inner_texts() == ["Go back", "Next"]
    app.wait_for_state("left1")
    assert app.states == ["left1"]
    tap(page, "Next")
    app.wait_for_state("right1")
    page.wait_for_selector("body[data-state='right1']", timeout=WAIT_MS)
    page.wait_for_function(
        "document.getElementById('message').textContent === 'Tilt your head RIGHT'",
        timeout=WAIT_MS,
    )
    assert app.states == ["left1", "right1"]
    assert page.evaluate("document.body.dataset.expression") == "happy"
    page.wait_for_timeout(400)  # let the mouth's transition finish before the picture
    shot = screenshot(page, "face")
    if os.environ.get("SORTSKETCH_UPDATE_SCREENSHOTS") == "1":
        DOCS_SCREENSHOT.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(shot, DOCS_SCREENSHOT)


def test_the_page_reconnects_by_itself_after_a_server_restart(
    browser_page: Any, app: LiveApp
) -> None:
    page = browser_page
    open_face(page, app.screen.url)
    tap(page, "Next")
    app.wait_for_state("right1")
    port = app.screen.port
    app.call(app.screen.stop())
    page.wait_for_selector("body[data-connected='false']", timeout=WAIT_MS)
    assert page.locator("#status").inner_text() == "reconnecting…"
    app.call(app.screen.start())
    assert app.screen.port == port
    page.wait_for_selector("body[data-connected='true']", timeout=WAIT_MS)
    assert page.evaluate("document.body.dataset.state") == "right1"
    tap(page, "Next")
    app.wait_for_state("left2")
    page.wait_for_selector("body[data-state='left2']", timeout=WAIT_MS)
    assert page.locator("#message").inner_text() == "Tilt your head LEFT"
    assert app.states == ["left1", "right1", "left2"]


def test_with_a_token_the_page_loads_its_script_connects_and_taps(browser_page: Any) -> None:
    from browser import serve_in_thread
    from reactivex import Subject

    token = "face-browser-0123456789"
    sink: Subject[dict[str, Any]] = Subject()
    source = make_touchscreen_driver(["nextTapped"], token=token)(sink)
    taps: list[bool] = []
    tapped = threading.Event()
    source.streams()["nextTapped"].subscribe(lambda v: (taps.append(v), tapped.set()))
    sink.on_next({"show": "With a token", "buttons": ["Next"], "state": "read"})
    page = browser_page
    with serve_in_thread(source.app) as url:
        refused = page.goto(url)
        assert refused is not None and refused.status == 403
        page.goto(f"{url}/?token={token}")
        page.wait_for_selector("body[data-connected='true'][data-state='read']", timeout=WAIT_MS)
        assert page.locator("#message").inner_text() == "With a token"
        assert page.evaluate("getComputedStyle(document.body).margin") == "0px"  # face.css loaded
        tap(page, "Next")
        assert tapped.wait(WAIT_MS / 1000)
        page.goto("about:blank")  # closes the websocket, so the server can stop at once
    source.dispose()
    assert taps == [True]
