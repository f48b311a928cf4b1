"""Radiometric thermal cameras: live over V4L2 with OpenCV, replayed from files, and recording.

Every source ends in the same place: 16-bit raw readings decoded to °C with a validity mask by
one :class:`RawDecoder`, so a live frame, a replayed frame and a simulated frame are the same
kind of thing.

- ``centikelvin``: Lepton on a PureThermal board in radiometric (TLinear) mode delivers
  ``Y16`` frames of 0.01 K; 0 means no reading.
- ``flir_raw``: FLIR ONE and similar deliver raw sensor counts; the Planck constants of the
  camera (R1, R2, B, F, O) turn them into temperature, with the object's emissivity and the
  reflected apparent temperature taken out of the measured radiance.

Recordings are always centi-kelvin in ``uint16`` (0 = no reading, readings at or above the
saturation level kept as the camera gave them), in one of three containers chosen by suffix: a
directory of 16-bit PNGs, a 16-bit FFV1 ``.mkv`` (lossless) or a ``.npy`` stack. A sidecar CSV
(``index,timestamp_s``) keeps the frame indices and times, so replay shows the original drops
and pacing.
"""

from __future__ import annotations

import csv
import queue
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Literal

import cv2
import numpy as np

from .interfaces import CameraError, Frame, ThermalCamera

Clock = Callable[[], float]
Encoding = Literal["centikelvin", "flir_raw"]

KELVIN_OFFSET = 273.15
#: consecutive failed grabs after which a live camera is considered gone
_GRAB_FAILURES = 5
#: how long a pacer sleeps at a time while it does not know its clock's rate yet (s)
_UNKNOWN_RATE_STEP_S = 0.002


# --- decoding -------------------------------------------------------------------------------
@dataclass(frozen=True)
class PlanckCalibration:
    """A FLIR camera's calibration: raw counts S ↔ temperature T (K).

    ``S = R1 / (R2 · (exp(B / T) − F)) − O`` for a black body. A grey object of emissivity ε
    reflects the surroundings at ``reflected_c``; its own signal is
    ``(S − (1 − ε) · S_reflected) / ε``.
    """

    r1: float
    r2: float
    b: float
    f: float
    o: float
    emissivity: float = 1.0
    reflected_c: float = 25.0

    def __post_init__(self) -> None:
        if not (0.0 < self.emissivity <= 1.0):
            raise ValueError(f"emissivity must be in (0, 1], got {self.emissivity}")
        if min(self.r1, self.r2, self.b, self.f) <= 0:
            raise ValueError("Planck constants R1, R2, B and F must be positive")

    def raw_of_kelvin(self, kelvin: np.ndarray | float) -> np.ndarray:
        """Black-body raw counts at ``kelvin``."""
        t = np.asarray(kelvin, dtype=np.float64)
        return self.r1 / (self.r2 * (np.exp(self.b / t) - self.f)) - self.o

    def celsius(self, raw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(h, w) raw counts → (°C float64, bool where the counts mean a temperature)."""
        s = np.asarray(raw, dtype=np.float64)
        reflected = self.raw_of_kelvin(self.reflected_c + KELVIN_OFFSET)
        signal = (s - (1.0 - self.emissivity) * reflected) / self.emissivity + self.o
        with np.errstate(divide="ignore", invalid="ignore"):
            argument = self.r1 / (self.r2 * signal) + self.f
            kelvin = self.b / np.log(argument)
        ok = (signal > 0) & (argument > 1.0) & np.isfinite(kelvin)
        return np.where(ok, kelvin - KELVIN_OFFSET, np.nan), ok


class RawDecoder:
    """16-bit raw frames → °C and validity, for one camera's encoding.

    A pixel is valid when it holds a reading and that reading is below ``saturation_c``: a
    saturated pixel only says "this hot or hotter", so it keeps its reading but is not valid.
    """

    def __init__(
        self,
        encoding: Encoding = "centikelvin",
        *,
        saturation_c: float = 150.0,
        planck: PlanckCalibration | None = None,
    ) -> None:
        if encoding not in ("centikelvin", "flir_raw"):
            raise ValueError(f"unknown camera encoding {encoding!r} (centikelvin or flir_raw)")
        if encoding == "flir_raw" and planck is None:
            raise ValueError("the flir_raw encoding needs the camera's Planck constants")
        self.encoding = encoding
        self.saturation_c = float(saturation_c)
        self.planck = planck

    def decode(self, raw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(h, w) uint16 → (celsius float32 with NaN where no reading, valid bool)."""
        if raw.dtype != np.uint16 or raw.ndim != 2:
            raise CameraError(f"expected a 2-D uint16 raw frame, got {raw.dtype} {raw.shape}")
        if self.encoding == "centikelvin":
            celsius = raw.astype(np.float32)
            celsius *= np.float32(0.01)
            celsius -= np.float32(KELVIN_OFFSET)
            celsius[raw == 0] = np.nan
            # compared as codes: the saturation code must not turn valid by float rounding
            limit = round((self.saturation_c + KELVIN_OFFSET) * 100.0)
            return celsius, (raw > 0) & (raw < limit)
        assert self.planck is not None
        celsius, reading = self.planck.celsius(raw)
        with np.errstate(invalid="ignore"):
            valid = reading & (celsius < self.saturation_c)
        return celsius.astype(np.float32), valid


def centikelvin(celsius: np.ndarray, valid: np.ndarray, saturation_c: float) -> np.ndarray:
    """°C frame → uint16 centi-kelvin, the recording format (inverse of the ``centikelvin`` decode).

    Invalid pixels are stored as 0 (no reading) unless they are saturated readings, which keep
    their value so that a replay still shows where the camera was blinded.
    """
    # float32 is exact enough: codes are 0.01 K apart, float32 errors near 400 K are ~3e-5 K
    c = np.asarray(celsius, dtype=np.float32)
    with np.errstate(invalid="ignore"):
        keep = (valid | (c >= saturation_c)) & np.isfinite(c)
        scaled = (c + np.float32(KELVIN_OFFSET)) * np.float32(100.0)
        np.rint(scaled, out=scaled)
        np.clip(scaled, 1, 65535, out=scaled)
        raw = scaled.astype(np.uint16)
    raw[~keep] = 0
    return raw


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
    elif image.dtype == np.uint8 and image.size == 2 * width * height:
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
        capture = cv2.VideoCapture(self.source, self.api, params)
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


# --- files: recording and replay ------------------------------------------------------------
def _format_of(path: Path) -> Literal["png", "mkv", "npy"]:
    if path.suffix.lower() == ".mkv":
        return "mkv"
    if path.suffix.lower() == ".npy":
        return "npy"
    if path.suffix == "":
        return "png"
    raise ValueError(f"{path}: recordings are a directory of PNGs, a .mkv or a .npy file")


def _sidecar(path: Path) -> Path:
    return path / "frames.csv" if _format_of(path) == "png" else path.with_name(path.name + ".csv")


class FrameRecorder:
    """Writes frames as they come, each one on disk before the next (a crash loses one frame).

    ``path`` chooses the container: a directory (16-bit PNG per frame), ``.mkv`` (16-bit FFV1)
    or ``.npy`` (a stack whose header is rewritten after every frame, so it always loads).
    """

    def __init__(self, path: str | Path, *, frame_rate_hz: float, saturation_c: float = 150.0):
        self.path = Path(path)
        self.kind = _format_of(self.path)
        self.frame_rate_hz = frame_rate_hz
        self.saturation_c = saturation_c
        self.count = 0
        self._shape: tuple[int, int] | None = None
        self._writer: cv2.VideoWriter | None = None
        self._npy: IO[bytes] | None = None
        if self.kind == "png":
            self.path.mkdir(parents=True, exist_ok=True)
        self._times = _sidecar(self.path).open("w", newline="")
        self._times.write("index,timestamp_s\n")

    def write(self, frame: Frame) -> None:
        raw = centikelvin(frame.celsius, frame.valid, self.saturation_c)
        self.write_raw(raw, frame.index, frame.timestamp_s)

    def write_raw(self, raw: np.ndarray, index: int, timestamp_s: float) -> None:
        """Record one centi-kelvin frame as is (the bit-exact path)."""
        if raw.dtype != np.uint16 or raw.ndim != 2:
            raise ValueError(f"recordings hold 2-D uint16 frames, got {raw.dtype} {raw.shape}")
        if self._shape is None:
            self._shape = (raw.shape[0], raw.shape[1])
            self._start(self._shape)
        elif raw.shape != self._shape:
            raise ValueError(f"frame size changed from {self._shape} to {raw.shape}")
        if self.kind == "png":
            if not cv2.imwrite(str(self.path / f"frame_{self.count:06d}.png"), raw):
                raise OSError(f"{self.path}: cannot write PNG frame {self.count}")
        elif self.kind == "mkv":
            assert self._writer is not None
            self._writer.write(raw)
        else:
            assert self._npy is not None
            self._npy.write(np.ascontiguousarray(raw, dtype="<u2").tobytes())
            self._write_npy_header(self.count + 1)
            self._npy.flush()
        self.count += 1
        self._times.write(f"{index},{timestamp_s!r}\n")
        self._times.flush()

    def close(self) -> None:
        if self._writer is not None:
            self._writer.release()
            self._writer = None
        if self._npy is not None:
            self._npy.close()
            self._npy = None
        self._times.close()

    def __enter__(self) -> FrameRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _start(self, shape: tuple[int, int]) -> None:
        h, w = shape
        if self.kind == "mkv":
            self._writer = cv2.VideoWriter(
                str(self.path),
                cv2.CAP_FFMPEG,
                cv2.VideoWriter.fourcc(*"FFV1"),
                self.frame_rate_hz,
                (w, h),
                [cv2.VIDEOWRITER_PROP_DEPTH, cv2.CV_16U, cv2.VIDEOWRITER_PROP_IS_COLOR, 0],
            )
            if not self._writer.isOpened():
                raise OSError(f"{self.path}: OpenCV cannot write 16-bit FFV1 video here")
        elif self.kind == "npy":
            self._npy = self.path.open("w+b")
            self._write_npy_header(0)

    def _write_npy_header(self, count: int) -> None:
        """A fixed-size ``.npy`` version 1.0 header for ``count`` frames, at the file's start."""
        assert self._npy is not None and self._shape is not None
        h, w = self._shape
        text = f"{{'descr': '<u2', 'fortran_order': False, 'shape': ({count}, {h}, {w}), }}"
        body = text.ljust(_NPY_HEADER - 10 - 1) + "\n"
        end = self._npy.tell()
        self._npy.seek(0)
        self._npy.write(b"\x93NUMPY\x01\x00" + len(body).to_bytes(2, "little") + body.encode())
        self._npy.seek(max(end, _NPY_HEADER))


#: bytes of the .npy header, a multiple of 64 as the format asks, room for any count
_NPY_HEADER = 128


def read_recording(path: str | Path) -> Iterator[np.ndarray]:
    """The raw centi-kelvin frames of a recording, in order, as (h, w) uint16."""
    path = Path(path)
    kind = _format_of(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such recording")
    if kind == "npy":
        stack = np.load(path, mmap_mode="r")
        if stack.dtype != np.uint16 or stack.ndim != 3:
            raise ValueError(
                f"{path}: expected a (n, h, w) uint16 stack, got {stack.dtype} {stack.shape}"
            )
        for raw in stack:
            yield np.array(raw)
    elif kind == "png":
        for file in sorted(path.glob("*.png")):
            raw = cv2.imread(str(file), cv2.IMREAD_UNCHANGED)
            if raw is None or raw.dtype != np.uint16 or raw.ndim != 2:
                raise ValueError(f"{file}: not a 16-bit grey PNG")
            yield raw
    else:
        capture = cv2.VideoCapture(str(path), cv2.CAP_FFMPEG, [cv2.CAP_PROP_CONVERT_RGB, 0])
        if not capture.isOpened():
            raise ValueError(f"{path}: OpenCV cannot open this video")
        try:
            while True:
                ok, raw = capture.read()
                if not ok:
                    return
                if raw.dtype != np.uint16 or raw.ndim != 2:
                    raise ValueError(f"{path}: not a 16-bit grey video ({raw.dtype} {raw.shape})")
                yield raw
        finally:
            capture.release()


def read_timestamps(path: str | Path) -> list[tuple[int, float]] | None:
    """The ``(index, timestamp_s)`` sidecar of a recording, or None when it has none."""
    sidecar = _sidecar(Path(path))
    if not sidecar.exists():
        return None
    with sidecar.open(newline="") as f:
        rows = list(csv.DictReader(f))
    try:
        return [(int(r["index"]), float(r["timestamp_s"])) for r in rows]
    except (KeyError, ValueError) as e:
        raise ValueError(f"{sidecar}: not an index,timestamp_s table ({e})") from e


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
        _format_of(self.path)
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
