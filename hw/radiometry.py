"""Radiometry: 16-bit raw camera readings ↔ °C with a validity mask (pure computation).

Every camera ends here: one :class:`RawDecoder` per encoding, so that a live frame, a replayed
frame and a simulated frame are the same kind of thing.

- ``centikelvin``: Lepton on a PureThermal board in radiometric (TLinear) mode delivers
  ``Y16`` frames of 0.01 K; 0 means no reading.
- ``flir_raw``: FLIR ONE and similar deliver raw sensor counts; the Planck constants of the
  camera (R1, R2, B, F, O) turn them into temperature, with the object's emissivity and the
  reflected apparent temperature taken out of the measured radiance.

:func:`centikelvin` is the inverse of the centi-kelvin decoding: the recording format.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from .interfaces import CameraError

Encoding = Literal["centikelvin", "flir_raw"]

KELVIN_OFFSET = 273.15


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
