"""Radiometric thermal cameras: live over V4L2 with OpenCV, and replayed from recordings.

Both decode 16-bit raw frames with :class:`~laserfold.hw.radiometry.RawDecoder`; recordings
and their containers are :mod:`laserfold.hw.recording`.
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import cv2
import numpy as np

from .interfaces import CameraError, Frame, ThermalCamera
from .radiometry import RawDecoder
from .recording import format_of, open_capture, read_recording, read_timestamps

Clock = Callable[[], float]

#: consecutive failed grabs after which a live camera is considered gone
_GRAB_FAILURES = 5
#: how long a pacer sleeps at a time while it does not know its clock's rate yet (s)
_UNKNOWN_RATE_STEP_S = 0.002


def as_raw16(image: np.ndarray | None, width: int, height: int) -> np.ndarray:
    """What OpenCV returned for a 16-bit frame → (height, width) uint16.

    With ``CAP_PROP_CONVERT_RGB=0`` backends differ: most give (h, w) uint16, some the frame's
    bytes as one uint8 row (little-endian ``Y16``). Anything else means the device is not in a
    16-bit mode, and that is said plainly instead of decoding colours as temperatures.
    """
    if image is None:
        raise CameraError("the camera returned no image")
    if image.dtype == np.uint16:
        raw = image.reshape(image.shape[0], image.shape[1]) if image.ndim == 3 else image
        if image.ndim == 3 and image.shape[2] != 1:
            raise CameraError(f"expected one 16-bit channel, got {image.shape[2]} channels")
    elif image.dtype == np.uint8 and image.size == 2 * width * height and image.shape[0] == 1:
        # one row of bytes is how OpenCV's V4L2 backend hands over an unconverted buffer; a
        # (h, w, 2) byte image of the same size would be YUYV colour, not temperatures
        raw = np.ascontiguousarray(image).reshape(-1).view("<u2").reshape(height, width)
    else:
        raise CameraError(
            f"the camera delivers {image.dtype} {image.shape}, not 16-bit radiometric frames "
            "(set the device to Y16 / radiometric mode)"
        )
    if raw.shape != (height, width):
        raise CameraError(
            f"the camera delivers {raw.shape[1]}x{raw.shape[0]} frames, the profile says "
            f"{width}x{height} (the registration points would not match)"
        )
    return raw


# --- pacing against a clock -----------------------------------------------------------------
class ClockPacer:
    """Sleep until a clock reaches a time, for clocks that may run faster than the wall.

    A time-scaled simulation's clock runs ``k`` times faster than ``time.monotonic``. A clock
    that declares it (a ``time_scale`` attribute, as ``sim_hw.clock.SimClock`` has, on the
    clock or the object of a bound ``now``) is taken at its word; otherwise the pacer learns
    ``k`` from the two clocks, sleeping in short steps until it can tell, so that it neither
    spins nor oversleeps.
    """

    def __init__(self, clock: Clock) -> None:
        self.clock = clock
        owner = getattr(clock, "__self__", clock)
        declared = getattr(owner, "time_scale", None)
        self._declared = float(declared) if isinstance(declared, int | float) else None
        self._wall0 = time.monotonic()
        self._clock0 = clock()

    def rate(self) -> float | None:
        """Clock seconds per wall second: declared, or as observed (None until measurable)."""
        if self._declared is not None:
            return self._declared
        wall = time.monotonic() - self._wall0
        ticks = self.clock() - self._clock0
        return ticks / wall if wall > 0.05 and ticks > 0 else None

    def wait_until(self, target: float, timeout_s: float) -> bool:
        """True once ``clock() >= target``; False if ``timeout_s`` wall seconds pass first."""
        deadline = time.monotonic() + max(0.0, timeout_s)
        while True:
            now = self.clock()
            if now >= target:
                return True
            left = deadline - time.monotonic()
            if left <= 0:
                return False
            rate = self.rate()
            step = 0.9 * (target - now) / rate if rate else _UNKNOWN_RATE_STEP_S
            time.sleep(min(left, 0.05, max(2e-4, step)))


# --- live: V4L2 through OpenCV --------------------------------------------------------------
class V4l2Camera(ThermalCamera):
    """A radiometric camera on V4L2 (Lepton on PureThermal, FLIR ONE through a UVC bridge).

    OpenCV's V4L2 backend blocks in ``read`` with its own fixed timeout, so a grabber thread
    reads continuously and keeps only the newest frames (a queue of two): ``read(timeout_s)``
    then honours its timeout, and a reader that falls behind sees dropped frames as gaps in
    ``Frame.index`` rather than ever-older data. After a few failed grabs in a row the camera is
    gone and ``read`` raises :class:`CameraError`.

    ``source`` is a device path or an OpenCV index; ``api`` is the OpenCV backend
    (``cv2.CAP_V4L2``; any backend that delivers 16-bit frames works, which is how the tests
    run this class on a recorded FFV1 file).
    """

    def __init__(
        self,
        source: str | int,
        *,
        decoder: RawDecoder,
        frame_rate_hz: float = 8.7,
        resolution_px: tuple[int, int] = (160, 120),
        clock: Clock = time.monotonic,
        api: int = cv2.CAP_V4L2,
    ) -> None:
        self.source = source
        self.decoder = decoder
        self.frame_rate_hz = frame_rate_hz
        self.width, self.height = resolution_px
        self.clock = clock
        self.api = api
        self._capture: cv2.VideoCapture | None = None
        self._frames: queue.Queue[Frame] = queue.Queue(maxsize=2)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._error: CameraError | None = None

    def open(self) -> None:
        if self._thread is not None:
            return
        # the FFmpeg backend takes the raw-format request only when opening; V4L2 takes the
        # pixel format and size as properties once the device is open (as PureThermal docs do)
        params = [cv2.CAP_PROP_CONVERT_RGB, 0] if self.api == cv2.CAP_FFMPEG else []
        capture = open_capture(self.source, self.api, params)
        if not capture.isOpened():
            raise CameraError(f"cannot open camera {self.source!r}")
        if self.api == cv2.CAP_V4L2:
            capture.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter.fourcc("Y", "1", "6", " "))
            capture.set(cv2.CAP_PROP_FRAME_WIDTH, self.width)
            capture.set(cv2.CAP_PROP_FRAME_HEIGHT, self.height)
        capture.set(cv2.CAP_PROP_CONVERT_RGB, 0)
        self._capture = capture
        self._stop.clear()
        self._thread = threading.Thread(target=self._grab, name="v4l2-camera", daemon=True)
        self._thread.start()

    def read(self, timeout_s: float) -> Frame | None:
        if self._thread is None:
            raise CameraError("camera not open")
        deadline = time.monotonic() + max(0.0, timeout_s)
        while True:
            # short waits, so that a camera failing mid-wait is reported without delay
            left = deadline - time.monotonic()
            try:
                return self._frames.get(timeout=min(max(0.0, left), 0.05))
            except queue.Empty:
                if self._error is not None:
                    raise self._error from None
                if left <= 0:
                    return None

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        if self._capture is not None:
            self._capture.release()
            self._capture = None

    def _grab(self) -> None:
        assert self._capture is not None
        index, failures = 0, 0
        while not self._stop.is_set():
            ok, image = self._capture.read()
            stamp = self.clock()
            if not ok:
                failures += 1
                if failures >= _GRAB_FAILURES:
                    self._error = CameraError(f"camera {self.source!r} stopped delivering frames")
                    return
                continue
            failures = 0
            try:
                celsius, valid = self.decoder.decode(as_raw16(image, self.width, self.height))
            except CameraError as e:
                self._error = e
                return
            _put_newest(self._frames, Frame(stamp, celsius, valid, index))
            index += 1


def _put_newest(frames: queue.Queue[Frame], frame: Frame) -> None:
    """Queue ``frame``, discarding the oldest queued frame when the reader is behind."""
    while True:
        try:
            frames.put_nowait(frame)
            return
        except queue.Full:
            try:
                frames.get_nowait()
            except queue.Empty:
                pass


class ReplayCamera(ThermalCamera):
    """Frames from a recording, paced as they were recorded (or at ``frame_rate_hz``).

    With the recording's sidecar the original indices come back (drops stay visible) and frames
    keep their original spacing; without it frames are numbered in order at ``frame_rate_hz``.
    ``realtime=False`` hands frames out as fast as they are read, with the recorded times
    shifted to start at ``clock()`` when opened. At the end ``read`` waits its timeout and
    returns None, like a camera that has stopped.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        frame_rate_hz: float = 8.7,
        saturation_c: float = 150.0,
        clock: Clock = time.monotonic,
        realtime: bool = True,
    ) -> None:
        self.path = Path(path)
        format_of(self.path)
        if not self.path.exists():
            raise FileNotFoundError(f"{self.path}: no such recording")
        self.frame_rate_hz = frame_rate_hz
        self.decoder = RawDecoder("centikelvin", saturation_c=saturation_c)
        self.clock = clock
        self.realtime = realtime
        self._frames: Iterator[np.ndarray] | None = None
        self._times: list[tuple[int, float]] = []
        self._position = 0
        self._start = 0.0
        self._pacer = ClockPacer(clock)

    def open(self) -> None:
        self._frames = read_recording(self.path)
        self._times = read_timestamps(self.path) or []
        self._position = 0
        self._start = self.clock()
        self._pacer = ClockPacer(self.clock)

    def read(self, timeout_s: float) -> Frame | None:
        if self._frames is None:
            raise CameraError("replay camera not open")
        index, offset = self._slot(self._position)
        due = self._start + offset
        if self.realtime and not self._pacer.wait_until(due, timeout_s):
            return None
        try:
            raw = next(self._frames)
        except StopIteration:
            time.sleep(max(0.0, timeout_s))
            return None
        except (OSError, ValueError) as e:
            raise CameraError(str(e)) from e
        self._position += 1
        celsius, valid = self.decoder.decode(raw)
        return Frame(due, celsius, valid, index)

    def close(self) -> None:
        self._frames = None

    def _slot(self, position: int) -> tuple[int, float]:
        """Index and time offset (s) of the ``position``-th frame of the file."""
        if position < len(self._times):
            index, stamp = self._times[position]
            return index, stamp - self._times[0][1]
        if not self._times:
            return position, position / self.frame_rate_hz
        # frames past the end of the sidecar (a recording cut short): continue its numbering
        last_index, last_stamp = self._times[-1]
        extra = position - len(self._times) + 1
        offset = last_stamp - self._times[0][1] + extra / self.frame_rate_hz
        return last_index + extra, offset
