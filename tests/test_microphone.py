"""Tests of the microphone driver: level units, WAV decoding, WAV replay on virtual time."""

from __future__ import annotations

import logging
import math
import shutil
import subprocess
import threading
import wave
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import reactivex
import sounddevice
from reactivex import Notification
from reactivex.testing import TestScheduler

from sortsketch.drivers.microphone import (
    FLOOR_DB,
    MicrophoneSource,
    SoundDeviceBlockSource,
    WavBlockSource,
    block_level_db,
    block_levels_db,
    calibration_for,
    make_microphone_driver,
    read_wav,
)
from sortsketch.errors import SortsketchError, TraceFormatError, UsageError

needs_sox = pytest.mark.skipif(shutil.which("sox") is None, reason="needs sox (Debian: sox)")
needs_espeak = pytest.mark.skipif(
    shutil.which("espeak-ng") is None, reason="needs espeak-ng (Debian: espeak-ng)"
)

SINE_HALF_DB = 20 * math.log10(0.5 / math.sqrt(2))  # -9.03: a sine of amplitude 0.5


def reference_level(samples: list[float], calibration_db: float = 0.0) -> float:
    """Scalar reference for block_levels_db: the module docstring's formula, literally."""
    mean = sum(samples) / len(samples)
    mean_square = sum((s - mean) ** 2 for s in samples) / len(samples)
    if mean_square == 0.0:
        return FLOOR_DB
    return max(10 * math.log10(mean_square) + calibration_db, FLOOR_DB)


def sine(amplitude: float, seconds: float, rate: int = 16000, hz: float = 440.0) -> np.ndarray:
    t = np.arange(round(seconds * rate)) / rate
    return amplitude * np.sin(2 * np.pi * hz * t)


def write_wav16(path: Path, samples: np.ndarray, rate: int = 16000) -> Path:
    """A 16-bit mono PCM WAV written with the standard library."""
    with wave.open(str(path), "wb") as out:
        out.setnchannels(1)
        out.setsampwidth(2)
        out.setframerate(rate)
        out.writeframes((np.clip(samples, -1, 1) * 32767).round().astype("<i2").tobytes())
    return path


def sox(*args: str) -> None:
    subprocess.run(["sox", *args], check=True, capture_output=True)


def espeak(path: Path, text: str, *options: str) -> Path:
    subprocess.run(["espeak-ng", *options, "-w", str(path), text], check=True, capture_output=True)
    return path


def replay(path: Path, **options: Any) -> list[Any]:
    """voiceLevel of a WAV replayed on virtual time: (time, rounded level) and completion."""
    scheduler = TestScheduler()
    source = make_microphone_driver(f"wav:{path}", scheduler=scheduler, **options)(
        reactivex.never()
    )
    results = scheduler.start(lambda: source.streams()["voiceLevel"])
    rows: list[Any] = []
    for message in results.messages:
        value = message.value
        assert isinstance(value, Notification)
        rows.append((message.time, round(value.value, 2) if value.kind == "N" else value.kind))
    return rows


# --- the level computation ------------------------------------------------------


def test_a_sine_of_amplitude_half_reads_minus_9_dbfs() -> None:
    assert block_level_db(sine(0.5, 0.1)) == pytest.approx(SINE_HALF_DB, abs=1e-6)


def test_a_full_scale_square_wave_reads_0_and_a_full_scale_sine_minus_3() -> None:
    square = np.tile([1.0, -1.0], 800)
    assert block_level_db(square) == pytest.approx(0.0, abs=1e-9)
    assert block_level_db(sine(1.0, 0.1)) == pytest.approx(-3.0103, abs=1e-4)


def test_digital_silence_reads_the_floor_without_a_numpy_warning() -> None:
    with np.errstate(all="raise"):
        assert block_level_db(np.zeros(1600)) == FLOOR_DB


def test_a_dc_offset_is_not_sound() -> None:
    assert block_level_db(np.full(1600, 0.3)) == FLOOR_DB
    assert block_level_db(sine(0.5, 0.1) + 0.2) == pytest.approx(SINE_HALF_DB, abs=1e-6)


def test_calibration_shifts_the_level_but_never_below_the_floor() -> None:
    assert block_level_db(sine(0.5, 0.1), 10.0) == pytest.approx(SINE_HALF_DB + 10.0, abs=1e-6)
    assert block_level_db(sine(1e-6, 0.1), -20.0) == FLOOR_DB
    assert block_level_db(np.zeros(1600), 30.0) == FLOOR_DB


def test_calibration_for_maps_a_measured_spl_onto_the_reference_chain() -> None:
    # this microphone reads -40 dBFS where an SPL meter says 60 dB; reference: 60 - 120 = -60
    calibration = calibration_for(reading_db=-40.0, spl_db=60.0)
    assert calibration == -20.0
    amplitude = 10 ** (-40 / 20) * math.sqrt(2)  # a sine that reads -40 dBFS
    assert block_level_db(sine(amplitude, 0.1), calibration) == pytest.approx(-60.0, abs=1e-6)


def test_batched_levels_match_the_scalar_reference() -> None:
    rng = np.random.default_rng(7)
    gains = 10 ** rng.uniform(-6, 0, size=(5, 1))
    blocks = rng.normal(size=(5, 400)) * gains + rng.uniform(-0.1, 0.1, size=(5, 1))
    blocks[2] = 0.25  # constant: DC only
    levels = block_levels_db(blocks, calibration_db=3.0)
    assert levels.shape == (5,)
    expected = [reference_level(list(row), 3.0) for row in blocks]
    np.testing.assert_allclose(levels, expected, rtol=0, atol=1e-9)


def test_level_functions_reject_empty_and_multichannel_blocks() -> None:
    with pytest.raises(ValueError, match=r"at least one sample, got shape \(0,\)"):
        block_levels_db(np.zeros(0))
    with pytest.raises(ValueError, match=r"has shape \(n_samples,\), got \(1600, 2\)"):
        block_level_db(np.zeros((1600, 2)))


# --- WAV files ------------------------------------------------------------------------


@needs_sox
@pytest.mark.parametrize(
    ("options", "channels"),
    [
        ([], 1),  # sox's default: 32-bit integer in WAVE_FORMAT_EXTENSIBLE
        (["-b", "16"], 1),
        (["-b", "24", "-c", "2"], 2),
        (["-b", "8"], 1),
        (["-e", "floating-point"], 1),
        (["-e", "floating-point", "-b", "64"], 1),
    ],
)
def test_read_wav_decodes_what_sox_writes(
    tmp_path: Path, options: list[str], channels: int
) -> None:
    path = tmp_path / "tone.wav"
    sox("-n", "-r", "16000", *options, str(path), "synth", "0.5", "sine", "440", "vol", "0.5")
    audio = read_wav(path)
    assert audio.samplerate == 16000
    assert audio.samples.shape == (8000, channels)
    assert audio.duration_s == 0.5
    tolerance = 0.05 if "8" in options else 0.001  # 8-bit quantisation noise
    for channel in range(channels):
        level = block_level_db(audio.samples[:, channel])
        assert level == pytest.approx(SINE_HALF_DB, abs=tolerance)


def test_read_wav_reads_what_the_standard_library_writes(tmp_path: Path) -> None:
    samples = sine(0.5, 0.25)
    audio = read_wav(write_wav16(tmp_path / "w.wav", samples))
    np.testing.assert_allclose(audio.samples[:, 0], samples, atol=1 / 32767)


def test_read_wav_names_the_file_and_the_problem(tmp_path: Path) -> None:
    text = tmp_path / "notes.wav"
    text.write_text("not audio at all")
    with pytest.raises(TraceFormatError) as not_wav:
        read_wav(text)
    assert str(not_wav.value) == f"{text}: error: not a WAV file (no RIFF/WAVE header)"
    with pytest.raises(TraceFormatError) as missing:
        read_wav(tmp_path / "nope.wav")
    assert str(missing.value) == f"{tmp_path / 'nope.wav'}: error: cannot read WAV file: " + (
        "No such file or directory"
    )


def test_read_wav_rejects_an_encoding_it_cannot_decode(tmp_path: Path) -> None:
    path = write_wav16(tmp_path / "w.wav", sine(0.5, 0.1))
    data = bytearray(path.read_bytes())
    data[20:22] = (6).to_bytes(2, "little")  # format tag 6: A-law
    path.write_bytes(bytes(data))
    with pytest.raises(TraceFormatError, match=r"unsupported WAV encoding \(format tag 6, 16 bits"):
        read_wav(path)


# --- WAV replay on virtual time ---------------------------------------------------------


def test_a_replayed_wav_gives_one_level_per_block_at_exact_virtual_times(tmp_path: Path) -> None:
    # tick:   1      2      3      4      5      6    (+ 40 ms left over: dropped)
    # audio:  loud   loud   mute   mute   quiet  quiet
    # level:  -9.03  -9.03  -100   -100   -29.03 -29.03
    samples = np.concatenate([sine(0.5, 0.2), np.zeros(3200), sine(0.05, 0.2), sine(0.5, 0.04)])
    path = write_wav16(tmp_path / "scene.wav", samples)
    loud, quiet = round(SINE_HALF_DB, 2), round(SINE_HALF_DB - 20, 2)
    assert replay(path) == [
        (200.1, loud),
        (200.2, loud),
        (200.3, -100.0),
        (200.4, -100.0),
        (200.5, quiet),
        (200.6, quiet),
        (200.6, "C"),
    ]


def test_block_length_and_calibration_apply_to_a_replay(tmp_path: Path) -> None:
    path = write_wav16(tmp_path / "tone.wav", sine(0.5, 1.0))
    level = round(SINE_HALF_DB + 6.0, 2)
    assert replay(path, block_ms=250, calibration_db=6.0) == [
        (200.25, level),
        (200.5, level),
        (200.75, level),
        (201.0, level),
        (201.0, "C"),
    ]


def test_a_replay_stops_when_the_subscription_is_disposed(tmp_path: Path) -> None:
    path = write_wav16(tmp_path / "long.wav", sine(0.5, 60.0))
    scheduler = TestScheduler()
    source = make_microphone_driver(f"wav:{path}", block_ms=1000, scheduler=scheduler)(
        reactivex.never()
    )
    results = scheduler.start(lambda: source.streams()["voiceLevel"], disposed=205)
    assert [m.time for m in results.messages] == [201, 202, 203, 204]
    assert scheduler.clock == 205  # nothing left scheduled after disposal


@needs_espeak
def test_espeak_speech_is_loud_in_words_silent_in_pauses_and_follows_amplitude(
    tmp_path: Path,
) -> None:
    text = "Hello there. How are you today?"
    normal = espeak(tmp_path / "normal.wav", text, "-a", "100")
    soft = espeak(tmp_path / "soft.wav", text, "-a", "20")
    normal_levels = [level for _, level in replay(normal)[:-1]]
    soft_levels = [level for _, level in replay(soft)[:-1]]
    assert len(normal_levels) == int(read_wav(normal).duration_s / 0.1)
    words = [i for i, level in enumerate(normal_levels) if level > FLOOR_DB]
    assert max(normal_levels) > -25.0  # espeak-ng writes close to full scale
    assert FLOOR_DB in normal_levels  # the pause between the sentences
    # amplitude 20 vs 100: 20 log10(1/5) = -14 dB, in every block with speech
    differences = [normal_levels[i] - soft_levels[i] for i in words]
    assert differences == pytest.approx([14.0] * len(words), abs=1.5)


def test_a_replay_without_a_scheduler_runs_in_real_time(tmp_path: Path) -> None:
    path = write_wav16(tmp_path / "tone.wav", sine(0.5, 0.3))
    source = make_microphone_driver(f"wav:{path}")(reactivex.never())
    levels: list[float] = []
    done = threading.Event()
    source.streams()["voiceLevel"].subscribe(levels.append, on_completed=done.set)
    assert done.wait(60.0)  # 0.3 s of audio; the bound only stops a hang
    assert levels == pytest.approx([SINE_HALF_DB] * 3, abs=1e-3)
    source.dispose()


def test_wav_block_source_satisfies_the_same_source_as_the_live_one(tmp_path: Path) -> None:
    path = write_wav16(tmp_path / "tone.wav", sine(0.5, 0.35))
    blocks = WavBlockSource(path, 100, TestScheduler())
    blocks.setup()
    assert blocks.n_blocks == 3 and blocks.block_seconds == 0.1
    source = MicrophoneSource(blocks, 0.0)
    assert set(source.streams()) == {"voiceLevel"}
    source.dispose()
    assert blocks.n_blocks == 0


# --- the live path, without a sound card ------------------------------------------------


def test_live_callback_blocks_are_copied_and_delivered_on_the_scheduler(
    caplog: pytest.LogCaptureFixture,
) -> None:
    # tick 200: PortAudio fills its buffer and calls back; the block reaches the
    # subscriber on the injected scheduler, as a copy (PortAudio reuses the buffer)
    scheduler = TestScheduler()
    live = SoundDeviceBlockSource(None, 16000, 1600, scheduler)
    source = MicrophoneSource(live, 0.0)
    buffer = np.zeros((1600, 1), dtype=np.float32)
    raw: list[np.ndarray] = []
    levels: list[float] = []
    live.blocks().subscribe(raw.append)
    source.streams()["voiceLevel"].subscribe(levels.append)
    buffer[:, 0] = sine(0.5, 0.1)
    live._on_audio(buffer, 1600, None, sounddevice.CallbackFlags())
    buffer[:] = 0.0
    assert raw == [] and levels == []  # not yet: delivery waits for the scheduler
    scheduler.advance_by(0.01)
    assert levels == pytest.approx([SINE_HALF_DB], abs=1e-5)
    assert block_level_db(raw[0]) == pytest.approx(SINE_HALF_DB, abs=1e-5)
    with caplog.at_level(logging.WARNING):
        overflow = sounddevice.CallbackFlags(2)  # paInputOverflow
        live._on_audio(buffer, 1600, None, overflow)
        live._on_audio(buffer, 1600, None, overflow)
    assert [r.getMessage() for r in caplog.records] == [
        "microphone: input overflow, some audio blocks were lost"
    ]
    scheduler.advance_by(0.01)
    assert levels[1:] == [FLOOR_DB, FLOOR_DB]


def _has_input_device() -> bool:
    try:
        return any(d["max_input_channels"] > 0 for d in sounddevice.query_devices())
    except sounddevice.PortAudioError:
        return False


@pytest.mark.skipif(_has_input_device(), reason="this machine has a sound input device")
def test_without_a_sound_card_the_driver_says_so_at_setup() -> None:
    driver = make_microphone_driver()  # configuration is fine: no error yet
    with pytest.raises(SortsketchError) as error:
        driver(reactivex.never())
    assert str(error.value) == (
        "microphone: cannot open the default input device at 16000 Hz: "
        "Error querying device -1; this machine has no sound input device"
    )


@pytest.mark.skipif(_has_input_device(), reason="this machine has a sound input device")
def test_a_named_device_that_does_not_exist_is_reported_by_name() -> None:
    with pytest.raises(SortsketchError, match=r"cannot open input 'USB PnP Sound Device'"):
        make_microphone_driver("USB PnP Sound Device")(reactivex.never())


# --- configuration ---------------------------------------------------------------------


@pytest.mark.parametrize(
    ("spec", "options", "message"),
    [
        (-1, {}, "microphone: device index must be >= 0, got -1"),
        (True, {}, "microphone: device must be a name, an index or 'wav:PATH', got True"),
        (2.5, {}, "microphone: device must be a name, an index or 'wav:PATH', got 2.5"),
        ("  ", {}, "microphone: empty device name"),
        (None, {"samplerate": 0}, "microphone: samplerate must be a positive integer, got 0"),
        (None, {"block_ms": 0}, "microphone: block_ms must be a positive integer, got 0"),
        (None, {"block_ms": 1.5}, "microphone: block_ms must be a positive integer, got 1.5"),
        (
            None,
            {"samplerate": 22050, "block_ms": 1},
            "microphone: 1 ms at 22050 Hz is not a whole number of samples",
        ),
        (None, {"calibration_db": math.nan}, "microphone: calibration_db must be finite, got nan"),
        ("wav:/no/such/file.wav", {}, "microphone: no such WAV file: /no/such/file.wav"),
    ],
)
def test_bad_configuration_is_refused_before_any_device_is_touched(
    spec: Any, options: dict[str, Any], message: str
) -> None:
    with pytest.raises(UsageError) as error:
        make_microphone_driver(spec, **options)
    assert str(error.value) == message
