"""Microphone driver: how loud the robot's surroundings are, as ``voiceLevel``.

Sketches read one number per tick, ``voiceLevel``: the loudness of the audio
block recorded during that tick (one block per tick, 100 ms at 10 Hz).

Units: calibrated dBFS
----------------------
``voiceLevel = 20 * log10(rms) + calibration_db``, floored at :data:`FLOOR_DB`
(-100 dB), where ``rms`` is the root mean square of the block's mono samples on
the usual float scale (full scale = 1.0) after removing the block's mean (a
microphone's DC bias is not sound). With ``calibration_db = 0`` this is plain
dBFS: a full-scale square wave reads 0 dB, a full-scale sine -3.01 dB, a sine of
amplitude 0.5 -9.03 dB, digital silence exactly -100 dB.

Raw dBFS depends on the microphone's sensitivity and gain, so thresholds written
against it would not carry from one robot to another. ``calibration_db`` maps a
microphone onto the **reference chain**, one whose 0 dBFS is
:data:`REFERENCE_FULL_SCALE_SPL_DB` = 120 dB SPL (a 94 dB SPL tone reads
-26 dBFS, the sensitivity of common digital MEMS microphones). On the reference
chain ``voiceLevel ≈ SPL - 120``:

=============================================  ===========  ===============
situation                                       dB SPL       ``voiceLevel``
=============================================  ===========  ===============
digital silence (muted input)                   --           -100
quiet room                                      30-40        -90 to -80
normal speech, 1 m from the robot               55-65        -65 to -55
loud speech / raised voice, 1 m                 70-80        -50 to -40
shouting at 1 m                                 85-90        -35 to -30
=============================================  ===========  ===============

To calibrate a robot: play steady noise (or speak steadily) at the microphone,
read ``voiceLevel`` with ``calibration_db = 0`` and an SPL meter at the same
place, and pass :func:`calibration_for` of the two as ``calibration_db``. A
microphone's self-noise sets a floor above -100 that calibration cannot remove
(cheap webcam microphones bottom out around 35-45 dB SPL, i.e. -85 to -75).

Sources
-------
Blocks come from an :class:`AudioBlockSource`: :class:`SoundDeviceBlockSource`
records from a PortAudio input (via ``sounddevice``), :class:`WavBlockSource`
replays a WAV file at the block rate on an injected scheduler. Both feed the
same pure level computation (:func:`block_levels_db`), so a test that replays a
WAV on ``reactivex.testing.TestScheduler`` exercises the code the robot runs.
"""

from __future__ import annotations

import logging
import math
import struct
from dataclasses import dataclass
from datetime import timedelta
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
import reactivex
from numpy.typing import ArrayLike, NDArray
from reactivex import Observable, Subject
from reactivex import operators as ops
from reactivex.abc import DisposableBase, ObserverBase, SchedulerBase
from reactivex.disposable import Disposable, SerialDisposable
from reactivex.scheduler import EventLoopScheduler, TimeoutScheduler

from sortsketch.errors import SortsketchError, TraceFormatError, UsageError

if TYPE_CHECKING:
    from sortsketch.runtime.run import Driver

__all__ = [
    "FLOOR_DB",
    "REFERENCE_FULL_SCALE_SPL_DB",
    "AudioBlockSource",
    "MicrophoneOpenError",
    "MicrophoneSource",
    "SoundDeviceBlockSource",
    "WavAudio",
    "WavBlockSource",
    "block_level_db",
    "block_levels_db",
    "calibration_for",
    "make_microphone_driver",
    "read_wav",
]

logger = logging.getLogger(__name__)

FLOOR_DB = -100.0
"""The lowest ``voiceLevel``: what digital silence (and anything quieter) reads."""

REFERENCE_FULL_SCALE_SPL_DB = 120.0
"""Sound pressure level (dB SPL) that reads 0 dB on the reference chain."""

FloatArray = NDArray[np.float32]


class MicrophoneOpenError(SortsketchError):
    """The input device cannot be opened or started; ``reason`` says why (and what exists)."""

    def __init__(self, reason: str) -> None:
        """``microphone: REASON``."""
        self.reason = reason
        super().__init__(f"microphone: {reason}")


# --- the pure level computation ------------------------------------------------


def block_levels_db(blocks: ArrayLike, calibration_db: float = 0.0) -> NDArray[np.float64]:
    """Calibrated level (module docstring) of each block of mono samples.

    Args:
        blocks: samples on the float scale (full scale 1.0), shape
            ``(..., n_samples)``; the last axis is time within one block.
        calibration_db: offset added to the dBFS value (see :func:`calibration_for`).

    Returns:
        Levels in dB, shape ``(...)``, never below :data:`FLOOR_DB`.
    """
    samples = np.asarray(blocks, dtype=np.float64)
    if samples.ndim == 0 or samples.shape[-1] == 0:
        raise ValueError(f"an audio block needs at least one sample, got shape {samples.shape}")
    centred = samples - samples.mean(axis=-1, keepdims=True)
    mean_square = np.mean(np.square(centred), axis=-1)
    # silent: log10 would give -inf (and a warning); those blocks read the floor
    silent = mean_square <= 0.0
    safe = np.where(silent, 1.0, mean_square)
    level = 10.0 * np.log10(safe) + calibration_db
    return np.where(silent, FLOOR_DB, np.maximum(level, FLOOR_DB))


def block_level_db(block: ArrayLike, calibration_db: float = 0.0) -> float:
    """Calibrated level of one block of mono samples, shape ``(n_samples,)``."""
    samples = np.asarray(block)
    if samples.ndim != 1:
        raise ValueError(f"one mono block has shape (n_samples,), got {samples.shape}")
    return float(block_levels_db(samples, calibration_db))


def calibration_for(reading_db: float, spl_db: float) -> float:
    """The ``calibration_db`` that puts a microphone on the reference chain.

    Args:
        reading_db: ``voiceLevel`` read with ``calibration_db = 0`` (plain dBFS).
        spl_db: sound pressure level measured at the microphone at the same time.
    """
    return (spl_db - REFERENCE_FULL_SCALE_SPL_DB) - reading_db


# --- WAV files -------------------------------------------------------------------


_FORMAT_PCM = 1
_FORMAT_FLOAT = 3
_FORMAT_EXTENSIBLE = 0xFFFE


@dataclass(frozen=True)
class WavAudio:
    """A decoded WAV file.

    Attributes:
        samplerate: frames per second.
        samples: float32 on the full-scale-1.0 scale, shape ``(n_frames, n_channels)``.
    """

    samplerate: int
    samples: FloatArray

    @property
    def duration_s(self) -> float:
        """Length of the audio in seconds."""
        return self.samples.shape[0] / self.samplerate


def read_wav(path: str | Path) -> WavAudio:
    """Read an integer-PCM (8/16/24/32-bit) or float (32/64-bit) WAV file.

    Python 3.11's :mod:`wave` rejects ``WAVE_FORMAT_EXTENSIBLE``, which is what
    sox writes by default, hence this small RIFF reader.

    Raises:
        TraceFormatError: the file is missing, not a WAV, or in an unsupported encoding.
    """
    name = str(path)
    try:
        data = Path(path).read_bytes()
    except OSError as error:
        raise TraceFormatError(name, None, f"cannot read WAV file: {error.strerror}") from None
    if len(data) < 12 or data[:4] != b"RIFF" or data[8:12] != b"WAVE":
        raise TraceFormatError(name, None, "not a WAV file (no RIFF/WAVE header)")
    fmt: bytes | None = None
    pcm: bytes | None = None
    offset = 12
    while offset + 8 <= len(data):
        chunk_id = data[offset : offset + 4]
        (size,) = struct.unpack_from("<I", data, offset + 4)
        body = data[offset + 8 : offset + 8 + size]  # a streamed header may overstate size
        if chunk_id == b"fmt ":
            fmt = body
        elif chunk_id == b"data":
            pcm = body
        offset += 8 + size + (size & 1)
    if fmt is None or len(fmt) < 16:
        raise TraceFormatError(name, None, "WAV file has no valid 'fmt ' chunk")
    if pcm is None:
        raise TraceFormatError(name, None, "WAV file has no 'data' chunk")
    tag, channels, samplerate, _, block_align, bits = struct.unpack_from("<HHIIHH", fmt)
    if tag == _FORMAT_EXTENSIBLE and len(fmt) >= 26:
        (tag,) = struct.unpack_from("<H", fmt, 24)  # first two bytes of the SubFormat GUID
    if channels < 1 or samplerate < 1 or block_align != channels * ((bits + 7) // 8):
        raise TraceFormatError(
            name,
            None,
            f"inconsistent WAV format: {channels} channels, {samplerate} Hz, "
            f"{bits} bits, block align {block_align}",
        )
    n_frames = len(pcm) // block_align
    raw = pcm[: n_frames * block_align]
    samples = _decode(raw, tag, bits, name)
    return WavAudio(samplerate, samples.reshape(n_frames, channels))


def _decode(raw: bytes, tag: int, bits: int, name: str) -> FloatArray:
    """Interleaved sample bytes to float32 values, shape ``(n_samples,)``."""
    if tag == _FORMAT_PCM and bits == 8:
        return ((np.frombuffer(raw, np.uint8).astype(np.float32) - 128.0) / 128.0).astype(
            np.float32
        )
    if tag == _FORMAT_PCM and bits in (16, 32):
        ints = np.frombuffer(raw, np.dtype(f"<i{bits // 8}"))
        return (ints.astype(np.float64) / 2.0 ** (bits - 1)).astype(np.float32)
    if tag == _FORMAT_PCM and bits == 24:
        triples = np.frombuffer(raw, np.uint8).reshape(-1, 3).astype(np.int32)
        # place the 3 bytes in the top of an int32, then shift back to sign-extend
        ints = (triples[:, 0] << 8 | triples[:, 1] << 16 | triples[:, 2] << 24) >> 8
        return (ints.astype(np.float64) / 2.0**23).astype(np.float32)
    if tag == _FORMAT_FLOAT and bits in (32, 64):
        return np.frombuffer(raw, np.dtype(f"<f{bits // 8}")).astype(np.float32)
    raise TraceFormatError(
        name, None, f"unsupported WAV encoding (format tag {tag}, {bits} bits per sample)"
    )


# --- block sources -----------------------------------------------------------------


class AudioBlockSource(Protocol):
    """Where mono audio blocks come from: a live input device or a recording.

    Lifecycle: construct (stores configuration), :meth:`setup` (opens the device
    or file, raising :class:`SortsketchError` if it cannot), :meth:`blocks`,
    :meth:`dispose`.
    """

    @property
    def block_seconds(self) -> float:
        """Duration of one block."""
        ...

    def setup(self) -> None:
        """Open the device or file."""
        ...

    def blocks(self) -> Observable[FloatArray]:
        """Blocks of shape ``(n_samples,)``, each emitted once it has been recorded."""
        ...

    def dispose(self) -> None:
        """Release the device or file; ``blocks()`` completes."""
        ...


class WavBlockSource:
    """Replays a WAV file as consecutive blocks at the block rate.

    Block ``i`` covers ``[i, i+1) * block_seconds`` of the file and is emitted
    ``(i+1) * block_seconds`` after subscription, as a live device delivers a
    block once it has been recorded; times are computed from the subscription
    time (no drift). A trailing partial block is dropped, multi-channel audio is
    mixed down to mono, and the file's own sample rate is kept (block duration,
    not sample count, is what matches the tick). The stream completes after the
    last block. Each subscription replays from the start.
    """

    def __init__(self, path: str | Path, block_ms: int, scheduler: SchedulerBase | None = None):
        """Blocks of ``block_ms`` from ``path`` on ``scheduler``; :meth:`setup` reads the file."""
        self.path = Path(path)
        self.block_ms = block_ms
        self._scheduler = scheduler
        self._blocks: FloatArray | None = None

    @property
    def block_seconds(self) -> float:
        """Duration of one block."""
        return self.block_ms / 1000.0

    @property
    def n_blocks(self) -> int:
        """Number of whole blocks in the file (after :meth:`setup`)."""
        return 0 if self._blocks is None else int(self._blocks.shape[0])

    def setup(self) -> None:
        """Read and decode the file into blocks of shape ``(n_blocks, block_size)``."""
        audio = read_wav(self.path)
        block_size = round(audio.samplerate * self.block_ms / 1000)
        if block_size < 1:
            raise TraceFormatError(
                str(self.path), None, f"{audio.samplerate} Hz gives empty {self.block_ms} ms blocks"
            )
        mono = audio.samples.mean(axis=1, dtype=np.float32)
        n_blocks = mono.shape[0] // block_size
        self._blocks = mono[: n_blocks * block_size].reshape(n_blocks, block_size)

    def blocks(self) -> Observable[FloatArray]:
        """The file's blocks, paced on the scheduler (cold: replays per subscription)."""
        if self._blocks is None:
            raise RuntimeError("WavBlockSource.blocks() called before setup()")
        blocks = self._blocks
        period = self.block_seconds

        def subscribe(
            observer: ObserverBase[FloatArray], scheduler_: SchedulerBase | None = None
        ) -> DisposableBase:
            scheduler = self._scheduler or scheduler_ or TimeoutScheduler.singleton()
            start = scheduler.now
            pending = SerialDisposable()

            def emit(sched: SchedulerBase, state: int | None) -> DisposableBase | None:
                index = state or 0
                observer.on_next(blocks[index])
                if index + 1 == len(blocks):
                    observer.on_completed()
                    return None
                pending.disposable = sched.schedule_absolute(
                    start + timedelta(seconds=(index + 2) * period), emit, index + 1
                )
                return None

            if len(blocks) == 0:
                observer.on_completed()
                return Disposable()
            pending.disposable = scheduler.schedule_absolute(
                start + timedelta(seconds=period), emit, 0
            )
            return pending

        return reactivex.create(subscribe)

    def dispose(self) -> None:
        """Forget the decoded audio."""
        self._blocks = None


class SoundDeviceBlockSource:
    """Records blocks from a PortAudio input device through ``sounddevice``.

    PortAudio calls :meth:`_on_audio` on its own real-time thread with exactly
    ``block_size`` frames (a fixed ``blocksize`` guarantees that); the block is
    copied (PortAudio reuses the buffer) and handed to ``scheduler`` (default: a
    private event-loop thread), so no downstream code runs on the audio thread.
    Input overflows (blocks lost because the consumer was late) are logged once.
    """

    def __init__(
        self,
        device: str | int | None,
        samplerate: int,
        block_size: int,
        scheduler: SchedulerBase | None = None,
    ):
        """Store the device and block settings; :meth:`setup` opens the device."""
        self.device = device
        self.samplerate = samplerate
        self.block_size = block_size
        self._scheduler = scheduler
        self._own_scheduler: EventLoopScheduler | None = None
        self._subject: Subject[FloatArray] = Subject()
        self._stream: Any = None
        self._warned_overflow = False

    @property
    def block_seconds(self) -> float:
        """Duration of one block."""
        return self.block_size / self.samplerate

    def setup(self) -> None:
        """Check the device and start recording.

        Raises:
            MicrophoneOpenError: PortAudio is not installed, there is no (such) input
                device, or it does not support mono float input at this rate.
        """
        try:
            import sounddevice
        except OSError as error:
            raise MicrophoneOpenError(
                f"the PortAudio library is missing ({error}); "
                "install the Debian package libportaudio2"
            ) from None
        device = "the default input device" if self.device is None else f"input {self.device!r}"
        try:
            sounddevice.query_devices(self.device, kind="input")
            sounddevice.check_input_settings(
                device=self.device, channels=1, dtype="float32", samplerate=self.samplerate
            )
            stream = sounddevice.InputStream(
                samplerate=self.samplerate,
                blocksize=self.block_size,
                device=self.device,
                channels=1,
                dtype="float32",
                callback=self._on_audio,
            )
        except (sounddevice.PortAudioError, ValueError) as error:
            available = _describe_inputs(sounddevice)
            raise MicrophoneOpenError(
                f"cannot open {device} at {self.samplerate} Hz: {error}; {available}"
            ) from None
        if self._scheduler is None:
            self._own_scheduler = EventLoopScheduler()
        self._stream = stream
        try:
            stream.start()
        except sounddevice.PortAudioError as error:
            self.dispose()
            raise MicrophoneOpenError(f"cannot start {device}: {error}") from None

    def blocks(self) -> Observable[FloatArray]:
        """Recorded blocks, delivered on the scheduler (hot: recording runs from setup)."""
        scheduler = self._scheduler or self._own_scheduler
        if scheduler is None:
            return self._subject
        return self._subject.pipe(ops.observe_on(scheduler))

    def _on_audio(self, indata: NDArray[np.float32], frames: int, time: Any, status: Any) -> None:
        """PortAudio callback: ``indata`` has shape ``(frames, 1)``; copy it and pass it on."""
        if status and status.input_overflow and not self._warned_overflow:
            self._warned_overflow = True
            logger.warning("microphone: input overflow, some audio blocks were lost")
        self._subject.on_next(indata[:, 0].copy())

    def dispose(self) -> None:
        """Stop and close the stream; complete ``blocks()``."""
        stream, self._stream = self._stream, None
        if stream is not None:
            stream.stop()
            stream.close()
        self._subject.on_completed()
        if self._own_scheduler is not None:
            self._own_scheduler.dispose()
            self._own_scheduler = None


def _describe_inputs(sounddevice: Any) -> str:
    """A short list of the input devices PortAudio sees, for error messages."""
    try:
        devices = sounddevice.query_devices()
    except sounddevice.PortAudioError:
        return "PortAudio sees no devices"
    inputs = [f"{d['index']}: {d['name']}" for d in devices if d["max_input_channels"] > 0]
    if not inputs:
        return "this machine has no sound input device"
    return "input devices: " + ", ".join(inputs)


# --- the driver ---------------------------------------------------------------------


class MicrophoneSource:
    """What the microphone driver gives ``main``: the ``voiceLevel`` stream."""

    def __init__(self, blocks: AudioBlockSource, calibration_db: float):
        """``voiceLevel``: the level in dB of each of ``blocks``, plus ``calibration_db``."""
        self._blocks = blocks

        def level(block: FloatArray) -> float:
            return block_level_db(block, calibration_db)

        self._levels: Observable[float] = blocks.blocks().pipe(
            ops.map(level),
            ops.share(),
        )

    @property
    def block_seconds(self) -> float:
        """Time between two ``voiceLevel`` values."""
        return self._blocks.block_seconds

    def streams(self) -> dict[str, Observable[float]]:
        """``{"voiceLevel": levels}``, one calibrated level (dB, see module) per block."""
        return {"voiceLevel": self._levels}

    def dispose(self) -> None:
        """Release the device or file."""
        self._blocks.dispose()


WAV_PREFIX = "wav:"


def make_microphone_driver(
    spec: str | int | None = None,
    *,
    samplerate: int = 16000,
    block_ms: int = 100,
    scheduler: SchedulerBase | None = None,
    calibration_db: float = 0.0,
) -> Driver[object, MicrophoneSource]:
    """A microphone driver for a device or a WAV file; configuration is checked now.

    Args:
        spec: ``None`` for the default input device, a device index or (part of)
            a device name as ``sounddevice`` matches it, or ``"wav:PATH"`` to
            replay a WAV file as if recorded live.
        samplerate: device sample rate in Hz (a WAV file keeps its own).
        block_ms: block length; one ``voiceLevel`` per block, so match the tick.
        scheduler: where levels are delivered (and, for a WAV, what paces it).
        calibration_db: offset onto the reference chain (module docstring).

    Raises:
        UsageError: a bad value; the device itself is only opened when the
            driver is called, which raises :class:`SortsketchError` if it cannot.
    """
    if isinstance(spec, bool) or not isinstance(spec, str | int | None):
        raise UsageError(f"microphone: device must be a name, an index or 'wav:PATH', got {spec!r}")
    if isinstance(spec, int) and spec < 0:
        raise UsageError(f"microphone: device index must be >= 0, got {spec}")
    if isinstance(spec, str) and not spec.strip():
        raise UsageError("microphone: empty device name")
    if isinstance(samplerate, bool) or not isinstance(samplerate, int) or samplerate <= 0:
        raise UsageError(f"microphone: samplerate must be a positive integer, got {samplerate!r}")
    if isinstance(block_ms, bool) or not isinstance(block_ms, int) or block_ms <= 0:
        raise UsageError(f"microphone: block_ms must be a positive integer, got {block_ms!r}")
    if not math.isfinite(calibration_db):
        raise UsageError(f"microphone: calibration_db must be finite, got {calibration_db!r}")
    wav_path: Path | None = None
    if isinstance(spec, str) and spec.startswith(WAV_PREFIX):
        wav_path = Path(spec[len(WAV_PREFIX) :])
        if not wav_path.is_file():
            raise UsageError(f"microphone: no such WAV file: {wav_path}")
    elif (samplerate * block_ms) % 1000:
        raise UsageError(
            f"microphone: {block_ms} ms at {samplerate} Hz is not a whole number of samples"
        )

    def microphone_driver(sink: Observable[Any]) -> MicrophoneSource:
        """Open the device or file (the sink is unused: the microphone only reads)."""
        source: AudioBlockSource
        if wav_path is not None:
            source = WavBlockSource(wav_path, block_ms, scheduler)
        else:
            source = SoundDeviceBlockSource(
                spec, samplerate, samplerate * block_ms // 1000, scheduler
            )
        source.setup()
        return MicrophoneSource(source, calibration_db)

    return microphone_driver
