"""Speech driver: the robot says each text of its ``say`` sink, then reports ``sayFinished``.

Each text is synthesized by espeak-ng to a WAV file and played by an audio
player process (``pw-play``, ``paplay`` or ``aplay``, the first on ``PATH``,
unless one is configured). ``sayFinished`` emits the text once **playback has
ended**, i.e. the player process has exited, not when synthesis returns.

Behaviour a social robot needs:

* **Queueing.** A ``say`` that arrives while the robot is speaking waits for the
  current utterance (and any queued before it) to finish: the paper's programs
  wait for ``sayFinished`` before moving on, so cutting a sentence short would
  break them. Every ``say`` yields exactly one ``sayFinished``, in order.
* **No sound device.** With no player on ``PATH``, or once the player fails
  (non-zero exit, e.g. ALSA's "audio open error" on a machine without a sound
  card), a warning is logged once and from then on nothing is played:
  ``sayFinished`` follows after the utterance's duration (read from the WAV
  header) on the injected scheduler, so programs run the same, unheard.
* **Synthesis failure** of one text is logged and that text finishes at once,
  so a program waiting on it does not hang.
* **No espeak-ng** at all is a :class:`SortsketchError` at setup, naming the
  Debian package.

The subprocesses are the edge: :class:`EspeakRunner` runs them on worker
threads behind the :class:`SpeechRunner` protocol. :class:`SpeechSource` holds
the logic (queue, fallback timing) and only talks to its runner through
observables it moves onto the scheduler, so it is tested on
``reactivex.testing.TestScheduler`` with a scripted runner.
"""

from __future__ import annotations

import logging
import shlex
import shutil
import subprocess
import tempfile
import threading
import wave
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import reactivex
from reactivex import Observable, Subject
from reactivex import operators as ops
from reactivex.abc import DisposableBase, ObserverBase, SchedulerBase
from reactivex.disposable import Disposable
from reactivex.scheduler import TimeoutScheduler

from sortsketch.errors import SortsketchError, UsageError

if TYPE_CHECKING:
    from sortsketch.runtime.run import Driver

__all__ = [
    "PLAYERS",
    "EspeakRunner",
    "PlayerExit",
    "SpeechConfig",
    "SpeechRunner",
    "SpeechSource",
    "Utterance",
    "make_speech_driver",
    "wav_duration",
]

logger = logging.getLogger(__name__)

PLAYERS: tuple[tuple[str, ...], ...] = (("pw-play",), ("paplay",), ("aplay", "-q"))
"""Players tried in order when none is configured: command and options before the file."""

MIN_RATE_WPM = 80
MAX_RATE_WPM = 450  # espeak-ng's speed range; values outside it are silently clamped by espeak-ng
SUBPROCESS_TIMEOUT_S = 30.0


@dataclass(frozen=True)
class SpeechConfig:
    """Validated speech settings handed to a runner's ``setup``."""

    voice: str
    rate_wpm: int
    player: str | None


@dataclass(frozen=True)
class Utterance:
    """A synthesized text: where its audio is and how long it lasts."""

    text: str
    wav_path: Path | None
    duration_s: float


@dataclass(frozen=True)
class PlayerExit:
    """How a player process ended."""

    returncode: int
    stderr: str = ""

    @property
    def ok(self) -> bool:
        """Whether the audio was played (exit status 0)."""
        return self.returncode == 0


class SpeechRunner(Protocol):
    """The subprocess edge of the speech driver (synthesizer and player)."""

    def setup(self, config: SpeechConfig) -> list[str] | None:
        """Find the synthesizer and player; return the player command, or ``None`` if none.

        Raises:
            SortsketchError: the synthesizer or the configured player is unusable.
        """
        ...

    def synthesize(self, text: str) -> Observable[Utterance]:
        """One :class:`Utterance` for ``text``, then completion; an error if synthesis fails."""
        ...

    def play(self, utterance: Utterance) -> Observable[PlayerExit]:
        """One :class:`PlayerExit` when the player exits; disposing kills the player."""
        ...

    def discard(self, utterance: Utterance) -> None:
        """Delete the utterance's audio; it will not be played again."""
        ...

    def dispose(self) -> None:
        """Kill running players, stop worker threads, delete temporary files."""
        ...


def wav_duration(path: Path) -> float:
    """Duration in seconds of a PCM WAV file, from its header (frames / rate)."""
    with wave.open(str(path), "rb") as audio:
        return audio.getnframes() / audio.getframerate()


class EspeakRunner:
    """Runs espeak-ng and the player as subprocesses on two worker threads.

    Args:
        executable: the espeak-ng command (a name looked up on ``PATH``, or a path).
    """

    def __init__(self, executable: str = "espeak-ng"):
        """Store ``executable``; :meth:`setup` finds it and the player."""
        self.executable = executable
        self._config: SpeechConfig | None = None
        self._espeak: str | None = None
        self._player: list[str] | None = None
        self._workdir: Path | None = None
        self._executor: ThreadPoolExecutor | None = None
        self._lock = threading.Lock()
        self._running: set[subprocess.Popen[bytes]] = set()
        self._count = 0

    def setup(self, config: SpeechConfig) -> list[str] | None:
        """Find espeak-ng, check the voice, find the player, make a temporary directory."""
        espeak = shutil.which(self.executable)
        if espeak is None:
            raise SortsketchError(
                f"speech: {self.executable} not found on PATH; "
                "install the Debian package espeak-ng (apt-get install espeak-ng)"
            )
        probe = subprocess.run(
            [espeak, "-v", config.voice, "-q", ""],
            capture_output=True,
            text=True,
            timeout=SUBPROCESS_TIMEOUT_S,
            check=False,
        )
        if probe.returncode != 0:
            detail = probe.stderr.strip() or f"exit status {probe.returncode}"
            raise UsageError(
                f"speech: espeak-ng cannot use voice {config.voice!r}: {detail} "
                "(espeak-ng --voices lists them)"
            )
        self._player = self._find_player(config.player)
        self._config = config
        self._espeak = espeak
        self._workdir = Path(tempfile.mkdtemp(prefix="sortsketch-speech-"))
        self._executor = ThreadPoolExecutor(max_workers=2, thread_name_prefix="speech")
        return self._player

    @staticmethod
    def _find_player(player: str | None) -> list[str] | None:
        """The configured player's command line, else the first of :data:`PLAYERS` found."""
        if player is not None:
            command = shlex.split(player)
            found = shutil.which(command[0])
            if found is None:
                raise UsageError(f"speech: player {command[0]!r} not found on PATH")
            return [found, *command[1:]]
        for name, *options in PLAYERS:
            found = shutil.which(name)
            if found is not None:
                return [found, *options]
        return None

    def synthesize(self, text: str) -> Observable[Utterance]:
        """Run ``espeak-ng -w FILE --stdin`` (the text on stdin, so no text is an option)."""

        def subscribe(
            observer: ObserverBase[Utterance], scheduler: SchedulerBase | None = None
        ) -> DisposableBase:
            config, espeak, workdir, executor = self._ready()
            with self._lock:
                self._count += 1
                path = workdir / f"say-{self._count}.wav"
            cancelled = threading.Event()

            def job() -> None:
                try:
                    done = subprocess.run(
                        [espeak, "-v", config.voice, "-s", str(config.rate_wpm), "-w", str(path)]
                        + ["--stdin"],
                        input=text.encode(),
                        capture_output=True,
                        timeout=SUBPROCESS_TIMEOUT_S,
                        check=False,
                    )
                    if done.returncode != 0:
                        detail = done.stderr.decode(errors="replace").strip()
                        raise SortsketchError(
                            f"speech: espeak-ng failed on {text!r}: "
                            f"{detail or f'exit status {done.returncode}'}"
                        )
                    # espeak-ng writes no file at all for a text with nothing to say
                    utterance = (
                        Utterance(text, path, wav_duration(path))
                        if path.exists()
                        else Utterance(text, None, 0.0)
                    )
                except (OSError, subprocess.SubprocessError, wave.Error, SortsketchError) as error:
                    path.unlink(missing_ok=True)
                    if not cancelled.is_set():
                        observer.on_error(error)
                    return
                if cancelled.is_set():
                    path.unlink(missing_ok=True)
                    return
                observer.on_next(utterance)
                observer.on_completed()

            executor.submit(_guarded(job, observer))
            return Disposable(cancelled.set)

        return reactivex.create(subscribe)

    def play(self, utterance: Utterance) -> Observable[PlayerExit]:
        """Run the player on the utterance's file and wait for it to exit."""

        def subscribe(
            observer: ObserverBase[PlayerExit], scheduler: SchedulerBase | None = None
        ) -> DisposableBase:
            executor = self._ready()[3]
            if self._player is None or utterance.wav_path is None:
                observer.on_next(PlayerExit(0))
                observer.on_completed()
                return Disposable()
            command = [*self._player, str(utterance.wav_path)]
            lock = threading.Lock()
            started: list[subprocess.Popen[bytes]] = []
            cancelled = threading.Event()

            def job() -> None:
                with lock:
                    if cancelled.is_set():
                        return
                    try:
                        process = subprocess.Popen(
                            command,
                            stdin=subprocess.DEVNULL,
                            stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE,
                        )
                    except OSError as error:
                        observer.on_next(PlayerExit(127, f"cannot run {command[0]}: {error}"))
                        observer.on_completed()
                        return
                    started.append(process)
                    self._track(process, running=True)
                _, stderr = process.communicate()
                self._track(process, running=False)
                if cancelled.is_set():
                    return
                observer.on_next(PlayerExit(process.returncode, stderr.decode(errors="replace")))
                observer.on_completed()

            def kill() -> None:
                with lock:
                    cancelled.set()
                for process in started:
                    if process.poll() is None:
                        process.kill()

            executor.submit(_guarded(job, observer))
            return Disposable(kill)

        return reactivex.create(subscribe)

    def _track(self, process: subprocess.Popen[bytes], *, running: bool) -> None:
        with self._lock:
            if running:
                self._running.add(process)
            else:
                self._running.discard(process)

    def _ready(self) -> tuple[SpeechConfig, str, Path, ThreadPoolExecutor]:
        if (
            self._config is None
            or self._espeak is None
            or self._workdir is None
            or self._executor is None
        ):
            raise RuntimeError("EspeakRunner used before setup() or after dispose()")
        return self._config, self._espeak, self._workdir, self._executor

    def discard(self, utterance: Utterance) -> None:
        """Delete the utterance's WAV file."""
        if utterance.wav_path is not None:
            utterance.wav_path.unlink(missing_ok=True)

    def dispose(self) -> None:
        """Kill running players, stop the worker threads, remove the temporary directory."""
        with self._lock:
            running, self._running = self._running, set()
        for process in running:
            if process.poll() is None:
                process.kill()
        if self._executor is not None:
            self._executor.shutdown(wait=True, cancel_futures=True)
            self._executor = None
        if self._workdir is not None:
            shutil.rmtree(self._workdir, ignore_errors=True)
            self._workdir = None


def _guarded(job: Callable[[], None], observer: ObserverBase[Any]) -> Callable[[], None]:
    """``job`` for a worker thread: an unexpected exception goes to the observer, not lost."""

    def run() -> None:
        try:
            job()
        except Exception as error:  # the worker thread has nowhere else to report it
            observer.on_error(error)

    return run


class SpeechSource:
    """What the speech driver gives ``main``: ``sayFinished`` and ``speaking()``.

    Lifecycle: construct (stores the runner and scheduler), :meth:`attach` the
    ``say`` sink (starts speaking what it emits), :meth:`dispose`.

    Args:
        runner: a runner already set up.
        scheduler: where ``sayFinished`` is emitted and fallback time is counted.
        player: whether the runner found a player; ``False`` means timing only.
    """

    def __init__(self, runner: SpeechRunner, scheduler: SchedulerBase, *, player: bool):
        """Store the runner and scheduler (see the class docstring); nothing is spoken yet."""
        self._runner = runner
        self._scheduler = scheduler
        self._play_audio = player
        self._finished: Subject[str] = Subject()
        self._lock = threading.Lock()
        self._pending = 0
        self._subscription: DisposableBase | None = None

    def attach(self, say: Observable[str]) -> None:
        """Speak each text of ``say`` in order, one at a time (a new text is queued)."""
        self._subscription = say.pipe(
            ops.filter(self._is_text),
            ops.do_action(on_next=lambda _: self._count(+1)),
            ops.concat_map(self._speak),
        ).subscribe(
            on_next=self._on_finished,
            on_error=self._finished.on_error,
            on_completed=self._finished.on_completed,
            scheduler=self._scheduler,
        )

    def streams(self) -> dict[str, Observable[str]]:
        """``{"sayFinished": texts}``: each text once its playback has ended."""
        return {"sayFinished": self._finished}

    def speaking(self) -> bool:
        """True from a ``say`` until its ``sayFinished``, and while any text is queued."""
        with self._lock:
            return self._pending > 0

    def dispose(self) -> None:
        """Stop speaking (kills a running player), drop the queue, release the runner."""
        if self._subscription is not None:
            self._subscription.dispose()
            self._subscription = None
        with self._lock:
            self._pending = 0
        self._runner.dispose()

    @staticmethod
    def _is_text(text: object) -> bool:
        if isinstance(text, str):
            return True
        logger.error("speech: ignoring a say that is not text: %r", text)
        return False

    def _count(self, delta: int) -> None:
        with self._lock:
            self._pending = max(self._pending + delta, 0)

    def _on_finished(self, text: str) -> None:
        self._count(-1)
        self._finished.on_next(text)

    def _speak(self, text: str) -> Observable[str]:
        """Synthesize, then play or wait out one text; emits ``text`` once, at the end."""

        def failed(error: Exception, _: Observable[Utterance]) -> Observable[Utterance]:
            logger.error("%s", error)
            return reactivex.return_value(Utterance(text, None, 0.0))

        def perform(utterance: Utterance) -> Observable[object]:
            return self._perform(utterance).pipe(
                ops.finally_action(lambda: self._runner.discard(utterance))
            )

        return self._runner.synthesize(text).pipe(
            ops.observe_on(self._scheduler),
            ops.catch(failed),
            ops.concat_map(perform),
            ops.take(1),
            ops.map(lambda _: text),
        )

    def _perform(self, utterance: Utterance) -> Observable[object]:
        """Play the utterance, or wait its duration if there is no working player."""
        if utterance.wav_path is None:
            return reactivex.return_value(None)
        if not self._play_audio:
            return reactivex.timer(utterance.duration_s, scheduler=self._scheduler)
        started = self._scheduler.now

        def after(exit_: PlayerExit) -> Observable[object]:
            if exit_.ok:
                return reactivex.return_value(exit_)
            self._lose_player(exit_)
            elapsed = (self._scheduler.now - started).total_seconds()
            remaining = max(utterance.duration_s - elapsed, 0.0)
            return reactivex.timer(remaining, scheduler=self._scheduler)

        def broken(error: Exception, _: Observable[PlayerExit]) -> Observable[PlayerExit]:
            return reactivex.return_value(PlayerExit(-1, f"{type(error).__name__}: {error}"))

        return self._runner.play(utterance).pipe(
            ops.observe_on(self._scheduler),
            ops.catch(broken),
            ops.concat_map(after),
        )

    def _lose_player(self, exit_: PlayerExit) -> None:
        """Stop using a player that failed, saying so once."""
        if not self._play_audio:
            return
        self._play_audio = False
        lines = exit_.stderr.strip().splitlines()
        detail = lines[-1] if lines else "no message"
        logger.warning(
            "speech: the audio player failed (exit status %d: %s), no sound device? "
            "Speech is not heard from now on; sayFinished follows each text's duration",
            exit_.returncode,
            detail,
        )


def _is_command_line(player: object) -> bool:
    """Whether ``player`` is a non-empty shell-style command line."""
    if not isinstance(player, str):
        return False
    try:
        return bool(shlex.split(player))
    except ValueError:  # e.g. an unclosed quote
        return False


def make_speech_driver(
    *,
    voice: str = "en-us",
    rate_wpm: int = 160,
    player: str | None = None,
    scheduler: SchedulerBase | None = None,
    runner: SpeechRunner | None = None,
) -> Driver[str, SpeechSource]:
    """A text-to-speech driver; configuration is checked now, espeak-ng when it is called.

    Args:
        voice: espeak-ng voice (``espeak-ng --voices`` lists them).
        rate_wpm: speaking rate in words per minute, 80 to 450.
        player: player command line, e.g. ``"aplay -q -D plughw:1,0"`` (the WAV
            file is appended); ``None`` picks the first of :data:`PLAYERS` found.
        scheduler: where ``sayFinished`` is emitted; default: a timeout scheduler.
        runner: the subprocess edge; default: :class:`EspeakRunner`.

    Raises:
        UsageError: a bad value.
    """
    if not isinstance(voice, str) or not voice or any(c.isspace() for c in voice):
        raise UsageError(f"speech: voice must be an espeak-ng voice name, got {voice!r}")
    if (
        isinstance(rate_wpm, bool)
        or not isinstance(rate_wpm, int)
        or not MIN_RATE_WPM <= rate_wpm <= MAX_RATE_WPM
    ):
        raise UsageError(
            f"speech: rate_wpm must be an integer from {MIN_RATE_WPM} to {MAX_RATE_WPM}, "
            f"got {rate_wpm!r}"
        )
    if player is not None and not _is_command_line(player):
        raise UsageError(f"speech: player must be a command line, got {player!r}")
    config = SpeechConfig(voice, rate_wpm, player)

    def speech_driver(say: Observable[str]) -> SpeechSource:
        """Set up espeak-ng and the player, then speak what ``say`` emits."""
        edge = runner if runner is not None else EspeakRunner()
        command = edge.setup(config)
        if command is None:
            tried = ", ".join(name for name, *_ in PLAYERS)
            logger.warning(
                "speech: no audio player found (tried %s); speech is not heard, "
                "sayFinished follows each text's duration",
                tried,
            )
        source = SpeechSource(
            edge, scheduler or TimeoutScheduler.singleton(), player=command is not None
        )
        source.attach(say)
        return source

    return speech_driver
