"""Tests of the speech driver: queueing and fallback timing on virtual time, espeak-ng for real."""

from __future__ import annotations

import logging
import os
import shutil
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest
import reactivex
from reactivex import Notification, Observable
from reactivex import operators as ops
from reactivex.abc import DisposableBase, ObserverBase, SchedulerBase
from reactivex.disposable import Disposable
from reactivex.subject import Subject
from reactivex.testing import ReactiveTest, TestScheduler

from sortsketch.drivers.microphone import read_wav
from sortsketch.drivers.speech import (
    EspeakRunner,
    PlayerExit,
    SpeechConfig,
    SpeechSource,
    Utterance,
    make_speech_driver,
    wav_duration,
)
from sortsketch.errors import SortsketchError, UsageError

on_next = ReactiveTest.on_next

needs_espeak = pytest.mark.skipif(
    shutil.which("espeak-ng") is None, reason="needs espeak-ng (Debian: espeak-ng)"
)
DEVICE_ERROR = "aplay: main:831: audio open error: No such file or directory\n"


class ScriptedRunner:
    """A speech runner on virtual time: the subprocess edge, scripted.

    Synthesis takes ``synth_s``; a text lasts ``durations[text]`` seconds (default
    1); the player plays for that long and exits 0, unless ``fail_after`` is set:
    then it exits 1 with ALSA's device error after that many seconds. A text
    "boom" fails to synthesize.
    """

    def __init__(
        self,
        scheduler: TestScheduler,
        *,
        player: bool = True,
        fail_after: float | None = None,
        synth_s: float = 0.5,
        durations: dict[str, float] | None = None,
    ):
        self.scheduler = scheduler
        self.player = player
        self.fail_after = fail_after
        self.synth_s = synth_s
        self.durations = durations or {}
        self.config: SpeechConfig | None = None
        self.played: list[tuple[float, str]] = []
        self.killed: list[str] = []
        self.discarded: list[str] = []
        self.disposed = False

    def setup(self, config: SpeechConfig) -> list[str] | None:
        self.config = config
        return ["/usr/bin/aplay", "-q"] if self.player else None

    def synthesize(self, text: str) -> Observable[Utterance]:
        if text == "boom":
            return reactivex.timer(self.synth_s, scheduler=self.scheduler).pipe(
                ops.flat_map(lambda _: reactivex.throw(SortsketchError("speech: espeak-ng failed")))
            )
        utterance = Utterance(text, Path(f"/fake/{text}.wav"), self.durations.get(text, 1.0))
        return reactivex.timer(self.synth_s, scheduler=self.scheduler).pipe(
            ops.map(lambda _: utterance)
        )

    def play(self, utterance: Utterance) -> Observable[PlayerExit]:
        def subscribe(
            observer: ObserverBase[PlayerExit], _: SchedulerBase | None = None
        ) -> DisposableBase:
            self.played.append((self.scheduler.clock, utterance.text))
            finished = False
            if self.fail_after is None:
                delay, result = utterance.duration_s, PlayerExit(0)
            else:
                delay, result = self.fail_after, PlayerExit(1, DEVICE_ERROR)

            def exit_(_: SchedulerBase, __: Any) -> None:
                nonlocal finished
                finished = True
                observer.on_next(result)
                observer.on_completed()

            timer = self.scheduler.schedule_relative(delay, exit_)

            def kill() -> None:
                if not finished:
                    self.killed.append(utterance.text)
                timer.dispose()

            return Disposable(kill)

        return reactivex.create(subscribe)

    def discard(self, utterance: Utterance) -> None:
        self.discarded.append(utterance.text)

    def dispose(self) -> None:
        self.disposed = True


def speak(
    scheduler: TestScheduler,
    runner: ScriptedRunner,
    says: list[Any],
    probes: tuple[float, ...] = (),
    disposed: float = 1000,
) -> tuple[list[Any], dict[float, bool], SpeechSource]:
    """Run the driver on hot ``say`` events; return sayFinished, speaking() at probe times."""
    say = scheduler.create_hot_observable(says)
    source = make_speech_driver(scheduler=scheduler, runner=runner)(say)
    speaking: dict[float, bool] = {}

    def probe(_: SchedulerBase, at: Any) -> None:
        speaking[at] = source.speaking()

    for at in probes:
        scheduler.schedule_absolute(at, probe, at)
    results = scheduler.start(lambda: source.streams()["sayFinished"], disposed=disposed)
    finished = []
    for message in results.messages:
        value = message.value
        assert isinstance(value, Notification)
        finished.append((message.time, value.value if value.kind == "N" else value.kind))
    return finished, speaking, source


# --- queueing ---------------------------------------------------------------------------


def test_a_say_while_speaking_waits_its_turn() -> None:
    # time   210      210.5     211      212.5          213    214       230     231.5
    # say    A                  B                                        C
    # runner synth A  play A    (queued) A ends, synth B  play B  B ends  synth C  C ends
    # out                                A                       B                C
    scheduler = TestScheduler()
    runner = ScriptedRunner(scheduler, durations={"A": 2.0, "B": 1.0, "C": 1.0})
    finished, speaking, _ = speak(
        scheduler,
        runner,
        [on_next(210, "A"), on_next(211, "B"), on_next(230, "C")],
        probes=(209, 210.1, 213.5, 220, 230.1, 232),
    )
    assert finished == [(212.5, "A"), (214.0, "B"), (231.5, "C")]
    assert runner.played == [(210.5, "A"), (213.0, "B"), (230.5, "C")]
    assert speaking == {209: False, 210.1: True, 213.5: True, 220: False, 230.1: True, 232: False}
    assert runner.discarded == ["A", "B", "C"]
    assert runner.config == SpeechConfig("en-us", 160, None)


def test_the_same_text_twice_finishes_twice() -> None:
    scheduler = TestScheduler()
    runner = ScriptedRunner(scheduler, synth_s=0.0)
    finished, _, _ = speak(scheduler, runner, [on_next(210, "hi"), on_next(210, "hi")])
    assert finished == [(211.0, "hi"), (212.0, "hi")]


# --- no sound device ------------------------------------------------------------------


def test_without_a_player_speech_is_timed_from_the_wav_duration(
    caplog: pytest.LogCaptureFixture,
) -> None:
    scheduler = TestScheduler()
    runner = ScriptedRunner(scheduler, player=False, durations={"A": 1.3, "B": 0.7})
    with caplog.at_level(logging.WARNING):
        finished, _, _ = speak(scheduler, runner, [on_next(210, "A"), on_next(210, "B")])
    assert finished == [(211.8, "A"), (213.0, "B")]  # 210 + .5 + 1.3, then + .5 + .7
    assert runner.played == []
    assert [r.getMessage() for r in caplog.records] == [
        "speech: no audio player found (tried pw-play, paplay, aplay); speech is not heard, "
        "sayFinished follows each text's duration"
    ]


def test_a_player_that_fails_at_once_is_warned_about_once_and_then_not_used(
    caplog: pytest.LogCaptureFixture,
) -> None:
    # A: synth to 210.5, player fails at 210.5 -> finished at 210.5 + 2.0
    # B: synth to 213, no player any more      -> finished at 213 + 1.0
    scheduler = TestScheduler()
    runner = ScriptedRunner(scheduler, fail_after=0.0, durations={"A": 2.0, "B": 1.0})
    with caplog.at_level(logging.WARNING):
        finished, _, _ = speak(scheduler, runner, [on_next(210, "A"), on_next(211, "B")])
    assert finished == [(212.5, "A"), (214.0, "B")]
    assert runner.played == [(210.5, "A")]
    assert [r.getMessage() for r in caplog.records] == [
        "speech: the audio player failed (exit status 1: aplay: main:831: audio open error: "
        "No such file or directory), no sound device? Speech is not heard from now on; "
        "sayFinished follows each text's duration"
    ]


def test_a_player_that_dies_midway_finishes_when_the_audio_would_have_ended() -> None:
    scheduler = TestScheduler()
    runner = ScriptedRunner(scheduler, fail_after=1.0, durations={"A": 3.0})
    finished, _, _ = speak(scheduler, runner, [on_next(210, "A")])
    assert finished == [(213.5, "A")]  # played from 210.5, 3 s long; not 211.5 + 3


# --- failures and disposal -----------------------------------------------------------


def test_a_text_that_fails_to_synthesize_finishes_at_once_and_the_queue_goes_on(
    caplog: pytest.LogCaptureFixture,
) -> None:
    scheduler = TestScheduler()
    runner = ScriptedRunner(scheduler)
    with caplog.at_level(logging.ERROR):
        finished, _, _ = speak(
            scheduler, runner, [on_next(210, "boom"), on_next(210, 42), on_next(210, "ok")]
        )
    assert finished == [(210.5, "boom"), (212.0, "ok")]
    assert [r.getMessage() for r in caplog.records] == [
        "speech: ignoring a say that is not text: 42",
        "speech: espeak-ng failed",
    ]


def test_dispose_kills_the_player_and_drops_the_queue() -> None:
    scheduler = TestScheduler()
    runner = ScriptedRunner(scheduler, durations={"A": 5.0})
    say: Subject[str] = Subject()
    source = make_speech_driver(scheduler=scheduler, runner=runner)(say)
    finished: list[str] = []
    source.streams()["sayFinished"].subscribe(finished.append)
    say.on_next("A")
    say.on_next("B")
    scheduler.advance_to(2.0)  # A plays from 0.5 to 5.5, B is queued
    assert source.speaking()
    source.dispose()
    scheduler.advance_to(300.0)
    assert runner.killed == ["A"]
    assert runner.discarded == ["A"]
    assert runner.disposed
    assert finished == [] and not source.speaking()


def test_the_end_of_the_say_stream_ends_sayfinished_after_the_queue() -> None:
    scheduler = TestScheduler()
    runner = ScriptedRunner(scheduler, synth_s=0.0)
    say = scheduler.create_hot_observable(
        on_next(210, "A"), on_next(210, "B"), ReactiveTest.on_completed(210)
    )
    source = make_speech_driver(scheduler=scheduler, runner=runner)(say)
    results = scheduler.start(lambda: source.streams()["sayFinished"])
    assert [(m.time, str(m.value)) for m in results.messages] == [
        (211.0, "OnNext(A)"),
        (212.0, "OnNext(B)"),
        (212.0, "OnCompleted()"),
    ]


# --- configuration ------------------------------------------------------------------


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"voice": ""}, "speech: voice must be an espeak-ng voice name, got ''"),
        ({"voice": "en us"}, "speech: voice must be an espeak-ng voice name, got 'en us'"),
        ({"rate_wpm": 79}, "speech: rate_wpm must be an integer from 80 to 450, got 79"),
        ({"rate_wpm": 451}, "speech: rate_wpm must be an integer from 80 to 450, got 451"),
        ({"rate_wpm": 160.0}, "speech: rate_wpm must be an integer from 80 to 450, got 160.0"),
        ({"player": "  "}, "speech: player must be a command line, got '  '"),
        ({"player": "aplay '-D"}, 'speech: player must be a command line, got "aplay \'-D"'),
    ],
)
def test_bad_configuration_is_refused_before_anything_runs(
    options: dict[str, Any], message: str
) -> None:
    with pytest.raises(UsageError) as error:
        make_speech_driver(**options)
    assert str(error.value) == message


def test_without_espeak_ng_setup_names_the_debian_package(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("PATH", str(tmp_path))
    driver = make_speech_driver()
    with pytest.raises(SortsketchError) as error:
        driver(reactivex.never())
    assert str(error.value) == (
        "speech: espeak-ng not found on PATH; "
        "install the Debian package espeak-ng (apt-get install espeak-ng)"
    )


def _path_with(tmp_path: Path, *names: str) -> str:
    """A PATH holding espeak-ng and, as players, links to ``true`` under ``names``."""
    espeak = shutil.which("espeak-ng")
    true = shutil.which("true")
    assert espeak is not None and true is not None
    (tmp_path / "espeak-ng").symlink_to(espeak)
    for name in names:
        (tmp_path / name).symlink_to(true)
    return str(tmp_path)


@needs_espeak
def test_the_first_player_found_is_used_in_the_documented_order(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("PATH", _path_with(tmp_path, "aplay", "paplay"))
    runner = EspeakRunner()
    try:
        assert runner.setup(SpeechConfig("en-us", 160, None)) == [str(tmp_path / "paplay")]
    finally:
        runner.dispose()
    (tmp_path / "pw-play").symlink_to((tmp_path / "aplay").readlink())
    runner = EspeakRunner()
    try:
        assert runner.setup(SpeechConfig("en-us", 160, None)) == [str(tmp_path / "pw-play")]
    finally:
        runner.dispose()


@needs_espeak
def test_no_player_and_a_missing_configured_player_are_told_apart(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("PATH", _path_with(tmp_path))
    runner = EspeakRunner()
    try:
        assert runner.setup(SpeechConfig("en-us", 160, None)) is None
    finally:
        runner.dispose()
    with pytest.raises(UsageError) as error:
        EspeakRunner().setup(SpeechConfig("en-us", 160, "pw-play --volume 0.5"))
    assert str(error.value) == "speech: player 'pw-play' not found on PATH"


@needs_espeak
def test_an_unknown_voice_is_refused_at_setup_with_espeaks_reason() -> None:
    with pytest.raises(UsageError) as error:
        make_speech_driver(voice="xx-nonexistent")(reactivex.never())
    assert str(error.value) == (
        "speech: espeak-ng cannot use voice 'xx-nonexistent': "
        "Error: The specified espeak-ng voice does not exist. (espeak-ng --voices lists them)"
    )


# --- espeak-ng and players for real ----------------------------------------------------


def _synthesize(runner: EspeakRunner, text: str) -> Utterance:
    utterances: list[Utterance] = []
    done = threading.Event()
    runner.synthesize(text).subscribe(utterances.append, on_completed=done.set)
    assert done.wait(60.0)
    return utterances[0]


@needs_espeak
def test_espeak_ng_writes_a_wav_whose_header_gives_the_duration() -> None:
    fast, slow = EspeakRunner(), EspeakRunner()
    fast.setup(SpeechConfig("en-us", 320, None))
    slow.setup(SpeechConfig("en-us", 80, None))
    try:
        text = "-v is not an option here; hello, I am your robot."
        quick, long = _synthesize(fast, text), _synthesize(slow, text)
        assert quick.wav_path is not None and long.wav_path is not None
        audio = read_wav(quick.wav_path)  # decoded independently of the wave module
        assert quick.duration_s == pytest.approx(audio.duration_s, abs=1e-9)
        assert quick.duration_s == wav_duration(quick.wav_path)
        assert 1.0 < quick.duration_s < long.duration_s
        assert long.duration_s / quick.duration_s > 2.5  # 80 vs 320 words per minute
        assert _synthesize(fast, "") == Utterance("", None, 0.0)
        fast.discard(quick)
        assert not quick.wav_path.exists()
    finally:
        fast.dispose()
        slow.dispose()
    assert long.wav_path.parent.exists() is False  # the temporary directory is gone


def _say_and_wait(source: SpeechSource, say: Subject[str], text: str) -> float:
    """Say ``text`` and return the real seconds until its sayFinished."""
    done = threading.Event()
    source.streams()["sayFinished"].subscribe(lambda t: done.set() if t == text else None)
    start = time.monotonic()
    say.on_next(text)
    assert done.wait(60.0), "sayFinished never came"
    return time.monotonic() - start


@needs_espeak
def test_say_finished_arrives_after_the_audio_with_the_default_player_or_none() -> None:
    # On this machine (no sound card) aplay fails at once and the duration is
    # waited out; with a sound card it plays, which takes as long.
    text = "Hello, nice to meet you."
    runner = EspeakRunner()
    say: Subject[str] = Subject()
    source = make_speech_driver(runner=runner)(say)
    try:
        duration = _synthesize(runner, text).duration_s
        elapsed = _say_and_wait(source, say, text)
        # late by synthesis and process starts only: generous, for a loaded machine
        assert duration * 0.95 <= elapsed <= duration + 10.0
        assert not source.speaking()
    finally:
        source.dispose()


@needs_espeak
@pytest.mark.skipif(shutil.which("aplay") is None, reason="needs aplay (Debian: alsa-utils)")
def test_say_finished_follows_the_player_exit_when_the_player_works(
    caplog: pytest.LogCaptureFixture,
) -> None:
    # ALSA's null device accepts audio without a sound card and without pacing,
    # so aplay exits at once: sayFinished comes from the exit, not a timer. The
    # text is long (about 12 s of audio) so that a timer could not be mistaken for
    # the exit even when synthesis and process starts are slow on a loaded machine.
    text = " ".join(["This sentence takes a couple of seconds to say out loud."] * 4)
    say: Subject[str] = Subject()
    runner = EspeakRunner()
    with caplog.at_level(logging.WARNING):
        source = make_speech_driver(player="aplay -q -D null", runner=runner)(say)
        try:
            duration = _synthesize(runner, text).duration_s
            elapsed = _say_and_wait(source, say, text)
        finally:
            source.dispose()
    assert duration > 8.0
    assert elapsed < duration / 2
    assert caplog.records == []


@needs_espeak
def test_dispose_kills_a_running_player_process(tmp_path: Path) -> None:
    pid_file = tmp_path / "player.pid"
    script = tmp_path / "player.py"
    script.write_text(
        "import os, sys, time\n"
        f"open({str(pid_file)!r}, 'w').write(str(os.getpid()))\n"
        "time.sleep(60)\n"
    )
    say: Subject[str] = Subject()
    source = make_speech_driver(player=f"{sys.executable} {script}")(say)
    say.on_next("Hello.")
    deadline = time.monotonic() + 60.0  # a Python start, generous for a loaded machine
    while not (pid_file.exists() and pid_file.read_text()) and time.monotonic() < deadline:
        time.sleep(0.05)
    pid = int(pid_file.read_text())
    assert source.speaking()
    source.dispose()
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)  # killed and reaped
