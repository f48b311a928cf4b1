"""``laserfold camera URL``: check a thermal camera at the machine, and record what it sees.

Before a job depends on a camera, this answers the questions that otherwise surface mid-job:
does the device deliver 16-bit radiometric frames of the profile's size, at what rate, with
drops or frozen frames, and do the temperatures look like the room. ``--record`` keeps the
frames (PNG directory, ``.mkv`` or ``.npy``, chosen by suffix) for ``--camera replay:FILE``.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import typer

from laserfold.planner.errors import InputError

from .cli_common import JsonOption, command, emit

if TYPE_CHECKING:
    from laserfold.hw.interfaces import ThermalCamera
    from laserfold.hw.recording import FrameRecorder


def watch(
    camera: ThermalCamera,
    seconds: float,
    recorder: FrameRecorder | None = None,
    *,
    wall_clock: Any = time.monotonic,
) -> dict[str, Any]:
    """Read frames for ``seconds`` of wall time; what they say about the camera.

    The camera must be open. Raises :class:`CameraError` when no frame arrives at all.
    """
    import numpy as np

    from laserfold.hw.frame_checks import FrameMonitor
    from laserfold.hw.interfaces import CameraError

    monitor = FrameMonitor()
    first = last = None
    low, high, invalid, pixels = math.inf, -math.inf, 0, 0
    deadline = wall_clock() + seconds
    while (left := deadline - wall_clock()) > 0:
        frame = camera.read(min(left, 1.0))
        if frame is None:
            continue
        monitor.check(frame)
        first = first or frame
        last = frame
        if frame.valid.any():
            readings = frame.celsius[frame.valid]
            low, high = min(low, float(readings.min())), max(high, float(readings.max()))
        invalid += int(np.count_nonzero(~frame.valid))
        pixels += frame.valid.size
        if recorder is not None:
            recorder.write(frame)
    if first is None or last is None:
        raise CameraError(f"no frame from the camera in {seconds:g} s")
    span = last.timestamp_s - first.timestamp_s
    received = monitor.frames
    return {
        **monitor.summary(),
        "size_px": [int(first.celsius.shape[1]), int(first.celsius.shape[0])],
        "nominal_rate_hz": camera.frame_rate_hz,
        "measured_rate_hz": round((received - 1) / span, 3) if span > 0 else None,
        "min_c": round(low, 2) if math.isfinite(low) else None,
        "max_c": round(high, 2) if math.isfinite(high) else None,
        "invalid_fraction": round(invalid / pixels, 5),
    }


@command("camera", help="Check a thermal camera: frame size, rate, drops, temperatures; record.")
def camera_check(
    url: str = typer.Argument(
        ..., help="sim://?…, v4l2:/dev/videoN, an OpenCV index or replay:FILE"
    ),
    seconds: float = typer.Option(5.0, "--seconds", help="How long to watch (s)."),
    record: Path | None = typer.Option(
        None, "--record", help="Keep the frames: a directory (PNGs), .mkv or .npy."
    ),
    machine_file: Path | None = typer.Option(
        None, "--machine", help="Machine profile (TOML) with the camera section."
    ),
    as_json: bool = JsonOption,
) -> None:
    from laserfold.hw.interfaces import CameraError
    from laserfold.hw.recording import FrameRecorder, format_of
    from laserfold.planner.profiles import load_machine

    from .camera_urls import open_camera

    if not (seconds > 0 and math.isfinite(seconds)):
        raise InputError(f"--seconds must be a positive number, got {seconds}")
    machine = load_machine(machine_file)
    if record is not None:
        try:
            format_of(record)
        except ValueError as e:
            raise InputError(str(e)) from None
    camera = open_camera(url, machine)
    if camera is None:
        raise InputError("camera URL 'none': there is no camera to check")
    recorder = None
    camera.open()
    try:
        if record is not None:
            recorder = FrameRecorder(
                record,
                frame_rate_hz=camera.frame_rate_hz,
                saturation_c=machine.camera.saturation_c,
            )
        result = watch(camera, seconds, recorder)
    except OSError as e:
        raise CameraError(f"{record}: cannot record ({e})") from None
    finally:
        camera.close()
        if recorder is not None:
            recorder.close()
    result["profile_size_px"] = list(machine.camera.resolution_px)
    result["recording"] = str(record) if record is not None else None
    emit(
        result,
        as_json,
        f"{result['frames']} frames {result['size_px'][0]}x{result['size_px'][1]} at "
        f"{result['measured_rate_hz']} Hz (profile {camera.frame_rate_hz:g} Hz), "
        f"{result['dropped']} dropped, {result['frozen_episodes']} frozen, "
        f"{result['min_c']}..{result['max_c']} °C"
        + (f", recorded to {record}" if record is not None else ""),
    )
