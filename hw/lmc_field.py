"""The galvo field of an LMC board: sheet millimetres ↔ galvo units, and EZCAD ``.cor`` files.

Galvo units run 0..0xFFFF across the lens field (``lens_field_mm``), 0x8000 at its centre, so
one millimetre is ``65536 / lens_field_mm`` units (meerk40t's lens size does the same). The
field centre sits over a sheet point (the work area's centre unless ``centre_mm`` says
otherwise); ``swap_xy`` exchanges the mirrors, ``flip_x`` / ``flip_y`` reverse an axis, applied
in that order, as a marker's wiring needs.

An EZCAD correction file corrects the lens's distortion on the board: a 65 × 65 grid of
(dx, dy) offsets in galvo units, uploaded on connect with ``WriteCorTable(1)`` and one
``WriteCorLine(dx, dy, first?0:1)`` per point, each offset as sign and magnitude (negative:
``-d + 0x8000``). Two layouts exist, as both references read them:

- ``LMC1COR_1.0`` (the label in UTF-16, 22 bytes), then 0x1FA header bytes (two bytes and 63
  doubles, the field scale among them), then 65 × 65 pairs of little-endian doubles;
- the older integer layout: a 22-byte label, 0xE header bytes, then 65 × 65 pairs of
  little-endian int32.

A file of any other size, or with offsets that do not fit a sign-magnitude word, is refused
with :class:`CorrectionError` before anything is sent to the board.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from pathlib import Path

from .lmc_protocol import CENTRE, UNITS_MAX

GRID = 65
FLOAT_LABEL = "LMC1COR_1.0"
LABEL_BYTES = 0x16
FLOAT_HEADER_BYTES = 0x1FA
INT_HEADER_BYTES = 0xE
FLOAT_FILE_BYTES = LABEL_BYTES + FLOAT_HEADER_BYTES + GRID * GRID * 16
INT_FILE_BYTES = LABEL_BYTES + INT_HEADER_BYTES + GRID * GRID * 8
#: the largest offset a sign-magnitude word carries
MAX_OFFSET = 0x7FFF


class CorrectionError(ValueError):
    """A correction file that cannot be read or is not an EZCAD ``.cor`` file."""


@dataclass(frozen=True)
class CorrectionTable:
    """65 × 65 (dx, dy) offsets in galvo units, row by row as in the file."""

    offsets: tuple[tuple[int, int], ...]
    layout: str  # "float" | "int"

    def words(self) -> list[tuple[int, int]]:
        """The offsets as ``WriteCorLine`` sends them: sign and magnitude."""
        return [(_sign_magnitude(dx), _sign_magnitude(dy)) for dx, dy in self.offsets]


def _sign_magnitude(d: int) -> int:
    return d if d >= 0 else -d + 0x8000


def from_sign_magnitude(word: int) -> int:
    return -(word - 0x8000) if word & 0x8000 else word


def load_correction(path: str | Path) -> CorrectionTable:
    """Read a ``.cor`` file in either layout; any problem is a :class:`CorrectionError`."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise CorrectionError(f"{path}: cannot read correction file ({e.strerror})") from None
    label = data[:LABEL_BYTES].decode("utf-16-le", errors="replace").rstrip("\x00")
    if label == FLOAT_LABEL:
        layout, start, size, fmt = "float", LABEL_BYTES + FLOAT_HEADER_BYTES, FLOAT_FILE_BYTES, "<d"
    else:
        layout, start, size, fmt = "int", LABEL_BYTES + INT_HEADER_BYTES, INT_FILE_BYTES, "<i"
    if len(data) != size:
        raise CorrectionError(
            f"{path}: not an EZCAD correction file ({len(data)} bytes; the "
            f"{'LMC1COR_1.0 float' if layout == 'float' else 'integer'} layout is {size})"
        )
    step = struct.calcsize(fmt)
    values = [v for (v,) in struct.iter_unpack(fmt, data[start:])]
    offsets: list[tuple[int, int]] = []
    for k in range(GRID * GRID):
        dx, dy = values[2 * k], values[2 * k + 1]
        if not (math.isfinite(dx) and math.isfinite(dy)):
            raise CorrectionError(f"{path}: point {k} is not a finite number")
        pair = (round(dx), round(dy))
        if max(abs(pair[0]), abs(pair[1])) > MAX_OFFSET:
            raise CorrectionError(
                f"{path}: point {k} offset {pair} is beyond ±{MAX_OFFSET} galvo units "
                f"(byte {start + 2 * k * step}); is this a correction file?"
            )
        offsets.append(pair)
    return CorrectionTable(tuple(offsets), layout)


def write_correction(path: str | Path, offsets: list[tuple[float, float]], layout: str) -> None:
    """Write a ``.cor`` file (for tests and for a user's identity table)."""
    if len(offsets) != GRID * GRID:
        raise ValueError(f"a correction table has {GRID * GRID} points, got {len(offsets)}")
    if layout == "float":
        head = FLOAT_LABEL.encode("utf-16-le") + bytes(FLOAT_HEADER_BYTES)
        body = b"".join(struct.pack("<dd", dx, dy) for dx, dy in offsets)
    elif layout == "int":
        head = b"LMC1COR_INT".ljust(LABEL_BYTES, b"\0") + bytes(INT_HEADER_BYTES)
        body = b"".join(struct.pack("<ii", round(dx), round(dy)) for dx, dy in offsets)
    else:
        raise ValueError(f"layout is 'float' or 'int', not {layout!r}")
    Path(path).write_bytes(head + body)


@dataclass(frozen=True)
class GalvoField:
    """Sheet mm ↔ galvo units for one lens and mirror wiring."""

    lens_field_mm: float
    centre_mm: tuple[float, float]
    swap_xy: bool = False
    flip_x: bool = False
    flip_y: bool = False

    @property
    def units_per_mm(self) -> float:
        return (UNITS_MAX + 1) / self.lens_field_mm

    def to_units(self, x_mm: float, y_mm: float) -> tuple[int, int]:
        """The galvo position of a sheet point; ValueError outside the field."""
        k = self.units_per_mm
        u = (x_mm - self.centre_mm[0]) * k
        v = (y_mm - self.centre_mm[1]) * k
        if self.swap_xy:
            u, v = v, u
        if self.flip_x:
            u = -u
        if self.flip_y:
            v = -v
        gx, gy = round(CENTRE + u), round(CENTRE + v)
        # the field's far edge is 0x10000 units from its near one: the last unit is 0xFFFF
        gx, gy = (UNITS_MAX if g == UNITS_MAX + 1 else g for g in (gx, gy))
        if not (0 <= gx <= UNITS_MAX and 0 <= gy <= UNITS_MAX):
            raise ValueError(
                f"({x_mm:g}, {y_mm:g}) mm is outside the {self.lens_field_mm:g} mm lens field"
            )
        return gx, gy

    def to_mm(self, gx: float, gy: float) -> tuple[float, float]:
        """The sheet point of a galvo position (the inverse of :meth:`to_units`)."""
        u, v = gx - CENTRE, gy - CENTRE
        if self.flip_y:
            v = -v
        if self.flip_x:
            u = -u
        if self.swap_xy:
            u, v = v, u
        k = self.units_per_mm
        return (self.centre_mm[0] + u / k, self.centre_mm[1] + v / k)

    def speed_word(self, mm_s: float) -> int:
        """A speed as galvo units per millisecond, rounded (see ``lmc_protocol``)."""
        return round(mm_s * self.units_per_mm / 1000.0)

    def speed_mm_s(self, word: int) -> float:
        return word * 1000.0 / self.units_per_mm
