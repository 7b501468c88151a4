"""The robot's devices for ``run --user robot``: built from the flags, opened in order.

:func:`robot_drivers` makes the camera, microphone, speech and (with ``--arm``) arm
drivers. Their factories check the configuration at once (a bad value is a
:class:`~sortsketch.errors.UsageError` before anything is opened); calling a driver opens
its device. :func:`~sortsketch.runtime.run.run` calls them in this order and, if one
cannot be opened, disposes the ones already open, last first, so a failed start closes
the camera, stops the microphone and turns the arm's torque off before the command ends.

A device that cannot be opened becomes a :class:`DeviceError` naming the flag the user
gave and the reason, in one line::

    sortsketch: error: --arm /dev/ttyNOPE: cannot open the port (No such file or directory)
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from reactivex import Observable
from reactivex.abc import SchedulerBase

from sortsketch.errors import SortsketchError, TraceFormatError

Driver = Callable[[Observable[Any]], Any]

#: The order devices are opened in (and disposed in reverse).
DEVICE_ORDER = ("camera", "microphone", "speech", "arm")


class DeviceError(SortsketchError):
    """A robot device could not be opened at start; names the flag, its value and why."""

    def __init__(self, flag: str, spec: str, reason: str) -> None:
        """``flag`` (``--camera``...) was given ``spec``, which could not be opened: ``reason``."""
        self.flag = flag
        self.spec = spec
        self.reason = reason
        super().__init__(f"{flag} {spec}: {reason}")


def device_spec(text: str) -> int | str:
    """A flag's value as a driver takes it: ``"0"`` is device index 0, anything else a name,
    path or URL."""
    return int(text) if text.isdigit() else text


def _reason(error: SortsketchError) -> str:
    """The part of a driver's error that says why, without the driver's own prefix."""
    reason = getattr(error, "reason", None)
    if isinstance(reason, str):
        return reason
    if isinstance(error, TraceFormatError):
        return error.message
    return str(error)


def _named(flag: str, spec: str, driver: Driver) -> Driver:
    """``driver``, with an error at opening reported as the flag ``flag`` = ``spec``."""

    def open_device(sink: Observable[Any]) -> Any:
        try:
            return driver(sink)
        except DeviceError:
            raise
        except SortsketchError as error:
            raise DeviceError(flag, spec, _reason(error)) from error

    return open_device


def robot_drivers(
    camera: str, mic: str | None, arm: str | None, scheduler: SchedulerBase
) -> dict[str, Driver]:
    """The robot's drivers in :data:`DEVICE_ORDER`, all on ``scheduler``.

    Args:
        camera: ``--camera``: a device index, a video file or a URL.
        mic: ``--mic``: a device index or name, ``wav:PATH``, or None for the default input.
        arm: ``--arm``: the arm's serial port, or None for no arm.
        scheduler: the run's scheduler.

    Raises:
        UsageError: a bad value, found before any device is opened.
    """
    from sortsketch.drivers.arm import make_arm_driver
    from sortsketch.drivers.camera import make_camera_driver
    from sortsketch.drivers.microphone import make_microphone_driver
    from sortsketch.drivers.speech import make_speech_driver

    microphone = make_microphone_driver(
        None if mic is None else device_spec(mic), scheduler=scheduler
    )
    drivers: dict[str, Driver] = {
        "camera": _named(
            "--camera", camera, make_camera_driver(device_spec(camera), scheduler=scheduler)
        ),
        # without --mic (the default input) and for speech (no flag) the drivers' own
        # errors already name the device: "microphone: ...", "speech: ..."
        "microphone": microphone if mic is None else _named("--mic", mic, microphone),
        "speech": make_speech_driver(scheduler=scheduler),
    }
    if arm:
        drivers["arm"] = _named("--arm", arm, make_arm_driver(arm, scheduler=scheduler))
    return drivers


__all__ = ["DEVICE_ORDER", "DeviceError", "device_spec", "robot_drivers"]
