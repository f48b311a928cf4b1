"""Recording thermal frames and reading recordings back (the containers, not the cameras).

Recordings are always centi-kelvin in ``uint16`` (0 = no reading, readings at or above the
saturation level kept as the camera gave them), in one of three containers chosen by suffix: a
directory of 16-bit PNGs, a 16-bit FFV1 ``.mkv`` (lossless) or a ``.npy`` stack. A sidecar CSV
(``index,timestamp_s``) keeps the frame indices and times, so a replay shows the original
drops and pacing.
"""

from __future__ import annotations

import csv
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Literal

import cv2
import numpy as np

from .interfaces import Frame
from .radiometry import centikelvin


def format_of(path: Path) -> Literal["png", "mkv", "npy"]:
    """The container a recording path names: a directory (no suffix), ``.mkv`` or ``.npy``."""
    if path.suffix.lower() == ".mkv":
        return "mkv"
    if path.suffix.lower() == ".npy":
        return "npy"
    if path.suffix == "":
        return "png"
    raise ValueError(f"{path}: recordings are a directory of PNGs, a .mkv or a .npy file")


def sidecar_of(path: Path) -> Path:
    """Where a recording keeps its ``index,timestamp_s`` table."""
    return path / "frames.csv" if format_of(path) == "png" else path.with_name(path.name + ".csv")


class FrameRecorder:
    """Writes frames as they come, each one on disk before the next (a crash loses one frame).

    ``path`` chooses the container: a directory (16-bit PNG per frame), ``.mkv`` (16-bit FFV1)
    or ``.npy`` (a stack whose header is rewritten after every frame, so it always loads).
    """

    def __init__(self, path: str | Path, *, frame_rate_hz: float, saturation_c: float = 150.0):
        self.path = Path(path)
        self.kind = format_of(self.path)
        self.frame_rate_hz = frame_rate_hz
        self.saturation_c = saturation_c
        self.count = 0
        self._shape: tuple[int, int] | None = None
        self._writer: cv2.VideoWriter | None = None
        self._npy: IO[bytes] | None = None
        if self.kind == "png":
            self.path.mkdir(parents=True, exist_ok=True)
        self._times = sidecar_of(self.path).open("w", newline="")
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
    kind = format_of(path)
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
        capture = open_capture(str(path), cv2.CAP_FFMPEG, [cv2.CAP_PROP_CONVERT_RGB, 0])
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


def open_capture(source: str | int, api: int, params: list[int]) -> cv2.VideoCapture:
    """``cv2.VideoCapture`` without its warning that unconverted frames are "at your own risk".

    Unconverted 16-bit frames are exactly what a radiometric camera is read for, so the warning
    OpenCV prints on every such open is muted while opening (errors still show).
    """
    level = cv2.utils.logging.getLogLevel()
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)
    try:
        return cv2.VideoCapture(source, api, params)
    finally:
        cv2.utils.logging.setLogLevel(level)


def read_timestamps(path: str | Path) -> list[tuple[int, float]] | None:
    """The ``(index, timestamp_s)`` sidecar of a recording, or None when it has none."""
    sidecar = sidecar_of(Path(path))
    if not sidecar.exists():
        return None
    with sidecar.open(newline="") as f:
        rows = list(csv.DictReader(f))
    try:
        return [(int(r["index"]), float(r["timestamp_s"])) for r in rows]
    except (KeyError, ValueError) as e:
        raise ValueError(f"{sidecar}: not an index,timestamp_s table ({e})") from e
