"""Material and machine profiles: TOML files read with ``tomllib``, validated strictly.

Unknown keys and out-of-range values are errors that name the key. Defaults are the paper's
setup (100 µm stainless steel on a 20 W, 1064 nm fiber marker); where the paper is silent the
default is documented at the field.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import (
    Field,
    SerializerFunctionWrapHandler,
    ValidationError,
    model_serializer,
    model_validator,
)

from .errors import InputError
from .schema import FiniteFloat, Point2, StrictModel, describe_validation_error

Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]
Fraction = Annotated[float, Field(gt=0, le=1, allow_inf_nan=False)]
Pixels = Annotated[int, Field(ge=1, le=8192)]


class FoldCalibration(StrictModel):
    """Fold angle reached after a number of passes, interpolated monotonically.

    Default: linear from the paper's calibration (Appendix A, Fig. "fold angle vs. cycle"),
    0° at 0 passes to 82.9° after 80 passes at 2 W and 30 mm/s. A measured table (CSV, see
    :func:`load_fold_calibration`) with three or more points is interpolated with PCHIP, the
    monotone cubic, so that more passes never mean less angle; beyond the last point the angle
    grows at the slope of the last interval (a crease folded further than it was calibrated
    for is an extrapolation, not an error).
    """

    passes: list[Annotated[float, Field(ge=0, allow_inf_nan=False)]] = [0.0, 80.0]
    angle_deg: list[Annotated[float, Field(ge=0, allow_inf_nan=False)]] = [0.0, 82.9]

    @model_validator(mode="after")
    def _monotonic(self) -> FoldCalibration:
        if len(self.passes) != len(self.angle_deg) or len(self.passes) < 2:
            raise ValueError("fold calibration needs at least two (passes, angle_deg) points")
        if any(b <= a for a, b in zip(self.passes, self.passes[1:], strict=False)):
            raise ValueError("fold calibration passes must increase strictly")
        if any(b < a for a, b in zip(self.angle_deg, self.angle_deg[1:], strict=False)):
            raise ValueError("fold calibration angles must not decrease")
        if self.angle_deg[-1] <= self.angle_deg[0]:
            raise ValueError("fold calibration must gain angle with passes")
        if self.passes[0] != 0 or self.angle_deg[0] != 0:
            raise ValueError("fold calibration must start at 0 passes and 0 degrees")
        if self.angle_deg[-1] == self.angle_deg[-2]:
            raise ValueError("fold calibration must still gain angle in its last interval")
        return self

    def angle_deg_after(self, passes: float) -> float:
        """Fold angle (degrees, unsigned) after ``passes`` passes on a flat crease."""
        xs, ys = self.passes, self.angle_deg
        if passes <= 0:
            return 0.0
        if passes >= xs[-1]:
            slope = (ys[-1] - ys[-2]) / (xs[-1] - xs[-2])
            return ys[-1] + slope * (passes - xs[-1])
        if len(xs) == 2:
            return ys[0] + (ys[1] - ys[0]) * (passes - xs[0]) / (xs[1] - xs[0])
        from scipy.interpolate import PchipInterpolator

        return float(PchipInterpolator(xs, ys)(passes))


class Material(StrictModel):
    """The sheet and its laser process (what passes it needs), per DESIGN.md's keys."""

    name: str = "stainless-steel-100um"
    thickness_mm: Positive = 0.1
    conductivity_w_mk: Positive = 16.3
    density_kg_m3: Positive = 8000.0
    specific_heat_j_kgk: Positive = 500.0
    #: convection coefficient to still air, applied on each face (top and bottom)
    convection_w_m2k: Annotated[float, Field(ge=0, allow_inf_nan=False)] = 10.0
    #: fraction of laser power absorbed. Not in the paper; 0.35 is the order reported for
    #: oxidised/marked stainless steel at 1064 nm (bare polished steel is nearer 0.3)
    absorptivity: Fraction = 0.35
    #: for the optional radiation loss; oxidised stainless steel is about 0.3-0.6
    emissivity: Fraction = 0.4
    ambient_c: Annotated[float, Field(ge=-50, le=100, allow_inf_nan=False)] = 25.0
    #: lateral standard deviation (mm) of the absorbed laser heat at the scale the thermal model
    #: and the thresholds work on. The beam itself is ~30 µm and heat evens out through 100 µm
    #: of steel in δ²/α ≈ 2.5 ms, so the true spot is a sub-millimetre spike of hundreds of °C
    #: lasting milliseconds: that spike *is* the forming mechanism. What overheats a part is
    #: the sheet temperature at the scale a thermal camera sees (FLIR ONE Pro: ~0.7 mm per
    #: pixel on a 110 mm field) and the 50² grid resolves (~2 mm); 1 mm makes T_u/T_l/T_limit
    #: thresholds on that temperature and makes the predicted peaks grid-independent from 50²
    #: up. A calibration parameter (``laserfold calibrate`` may fit it).
    heat_source_sigma_mm: Annotated[float, Field(gt=0, le=20, allow_inf_nan=False)] = 1.0
    #: process: cut passes through the sheet at cut power and speed. Markers cut foil with
    #: many fast passes (100-1000 mm/s, 10-50 passes for 0.1 mm stainless at 20 W); 12 at
    #: 400 mm/s is 0.03 s of beam per mm, 0.21 J/mm absorbed, some 9 times the energy that
    #: melts a 30 µm kerf. Each pass raises the line by ~16 °C at the model's scale, far
    #: below T_u from ambient, while back-to-back passes on one line pass T_u after 7 to 9.
    #: The cut energy dominates the heat of a many-faced net (the antenna: 900 mm of cuts),
    #: so fewer joules per mm is what keeps the planned delays short
    cut_power_w: Positive = 20.0
    cut_speed_mm_s: Positive = 400.0
    cut_passes: Annotated[int, Field(ge=1, le=1000)] = 12
    #: process: fold passes (temperature-gradient mechanism), the paper's 2 W at 30 mm/s:
    #: 0.023 J/mm absorbed per pass, ~25 °C above the sheet at the line
    fold_power_w: Positive = 2.0
    fold_speed_mm_s: Positive = 30.0
    #: in a TOML profile either a table (``passes = [...]``, ``angle_deg = [...]``) or the path
    #: of a CSV of measured points, relative to the TOML file (see :func:`load_fold_calibration`)
    fold_calibration: FoldCalibration = FoldCalibration()


class MarkerProfile(StrictModel):
    """How to reach the marker and how hard to drive its line."""

    #: ``sim://?…``, a device path, or any pyserial URL (``socket://``, ``rfc2217://``, ``spy://``)
    url: str = "sim://"
    baud: Annotated[int, Field(ge=1200, le=4_000_000)] = 115200
    #: status report polling rate (GRBL recommends at most 5 Hz)
    status_hz: Annotated[float, Field(gt=0, le=50, allow_inf_nan=False)] = 5.0
    #: bound on laser-on motion queued in the firmware (s): GRBL keeps the laser on when the
    #: host disappears, so this is how long the beam can stay on after a host crash
    max_queued_laser_s: Annotated[float, Field(gt=0, le=30, allow_inf_nan=False)] = 2.0
    #: silence after a request (a line, a status query) before the marker is taken for gone
    #: (s): laser off, job failed. Counted from what was sent, so a loaded host's own pauses
    #: do not count; a slow link (low baud, USB hub) may need more
    reply_timeout_s: Annotated[float, Field(gt=0, le=60, allow_inf_nan=False)] = 2.0


class GrblKinematics(StrictModel):
    """A stepper GRBL machine's motion settings, which the plan's timeline models.

    The firmware's ``$110``/``$111`` (here in mm/s), ``$120``/``$121`` and ``$11``: moves are
    trapezoids at these accelerations, rapids (``G0``) run at these rates along their direction,
    corners are taken at the junction-deviation speed (:mod:`.machine_motion`). The driver
    refuses a firmware whose settings would not run the plan as planned. A galvo marker speaking
    GRBL has no stepper acceleration worth modelling and leaves the section out: its timeline
    stays length over speed, travel at ``travel_speed_mm_s``.
    """

    max_rate_mm_s: tuple[Positive, Positive] = (300.0, 300.0)
    acceleration_mm_s2: tuple[Positive, Positive] = (1000.0, 1000.0)
    junction_deviation_mm: Annotated[float, Field(ge=0, le=10, allow_inf_nan=False)] = 0.01


class LmcProfile(StrictModel):
    """A BJJCZ "LMC" galvo board (EZCAD2): its lens field, wiring and laser source settings.

    Read by ``laserfold.hw.lmc`` for ``lmc://`` and ``sim-lmc://`` markers only; a GRBL machine
    leaves the section out.
    """

    #: side of the square lens field that galvo units 0..0xFFFF span (mm)
    lens_field_mm: Positive = 110.0
    #: the sheet point under the field centre (0x8000, 0x8000); default: the work area's centre
    centre_mm: Point2 | None = None
    swap_xy: bool = False
    flip_x: bool = False
    flip_y: bool = False
    #: EZCAD ``.cor`` correction file (float or int layout), relative to the profile's folder;
    #: uploaded on connect. Without one the board is told to run uncorrected
    correction_file: str | None = None
    #: fiber source pulse repetition rate (kHz) and, for a MOPA source, the pulse width (ns)
    frequency_khz: Annotated[float, Field(ge=1, le=4000, allow_inf_nan=False)] = 30.0
    pulse_width_ns: Annotated[int, Field(ge=1, le=2000)] | None = None
    #: galvo timing (µs): laser on after a jump, laser off after a mark, at a corner, after a jump
    laser_on_delay_us: Annotated[float, Field(ge=-32767, le=32767, allow_inf_nan=False)] = 100.0
    laser_off_delay_us: Annotated[float, Field(ge=-32767, le=32767, allow_inf_nan=False)] = 100.0
    polygon_delay_us: Annotated[float, Field(ge=0, le=655350, allow_inf_nan=False)] = 100.0
    jump_delay_us: Annotated[float, Field(ge=0, le=32767, allow_inf_nan=False)] = 200.0
    #: output port bits: laser enable and the red aiming light
    laser_bit: Annotated[int, Field(ge=0, le=15)] = 0
    light_bit: Annotated[int, Field(ge=0, le=15)] = 8
    #: list status polling rate (a USB round trip takes well under a millisecond)
    status_hz: Annotated[float, Field(gt=0, le=1000, allow_inf_nan=False)] = 100.0
    #: the aiming light's tracing speed for ``laserfold frame``
    light_speed_mm_s: Positive = 1000.0


class CameraProfile(StrictModel):
    """The thermal camera and how its pixels map onto the sheet."""

    #: ``sim://?…``, ``v4l2:/dev/video0``, an OpenCV index, ``replay:FILE`` or ``none``
    url: str = "sim://"
    frame_rate_hz: Annotated[float, Field(gt=0, le=120, allow_inf_nan=False)] = 8.7
    #: ``centikelvin`` (Lepton/PureThermal radiometric) or ``flir_raw`` (Planck constants below)
    encoding: Literal["centikelvin", "flir_raw"] = "centikelvin"
    #: (width, height) of the frames in pixels; ``reference_px`` are given in this image, so a
    #: camera delivering another size would be registered wrongly (160 x 120: Lepton 3.5)
    resolution_px: tuple[Pixels, Pixels] = (160, 120)
    #: four sheet points (mm) and the camera pixels (x, y) where they appear, for the homography
    reference_mm: tuple[Point2, Point2, Point2, Point2] = (
        (0.0, 0.0),
        (110.0, 0.0),
        (110.0, 110.0),
        (0.0, 110.0),
    )
    reference_px: tuple[Point2, Point2, Point2, Point2] = (
        (10.0, 110.0),
        (150.0, 110.0),
        (150.0, 10.0),
        (10.0, 10.0),
    )
    #: FLIR Planck constants for ``flir_raw`` (R1, R2, B, F, O) and the object emissivity
    planck_r1: Positive = 21106.77
    planck_r2: Positive = 0.012545258
    planck_b: Positive = 1501.0
    planck_f: Positive = 1.0
    planck_o: FiniteFloat = -7340.0
    #: object emissivity and reflected apparent temperature for ``flir_raw``; 1.0 reports the
    #: apparent (black-body) temperature, as a Lepton in radiometric mode does
    emissivity: Fraction = 1.0
    reflected_c: FiniteFloat = 25.0
    #: readings at or above this are saturated (FLIR ONE Pro: 150 °C)
    saturation_c: FiniteFloat = 150.0
    #: standard deviation of the lens blur (pixels): what the simulated camera blurs by and what
    #: ``laserfold calibrate`` renders the model through (a Lepton's lens: about half a pixel)
    psf_px: Annotated[float, Field(ge=0, le=10, allow_inf_nan=False)] = 0.5


class GuardProfile(StrictModel):
    """What the controller's guard watches while a job runs, and what it does when it trips.

    The hard limit itself is the machine's ``t_limit_c``; these are the model-disagreement rule
    and the reaction.
    """

    #: ``pause`` (hold, laser off, wait for an operator's resume) or ``abort`` (end the job)
    action: Literal["pause", "abort"] = "pause"
    #: measured sheet maximum above the predicted one by more than this (°C) ...
    margin_c: Annotated[float, Field(gt=0, le=500, allow_inf_nan=False)] = 20.0
    #: ... for this many consecutive frames means the model no longer describes the sheet
    frames: Annotated[int, Field(ge=1, le=1000)] = 3
    #: no camera frame for this long while the laser works trips the guard (s)
    camera_timeout_s: Annotated[float, Field(gt=0, le=60, allow_inf_nan=False)] = 2.0


class Machine(StrictModel):
    """The marker, its limits, the thermal thresholds and the attached devices."""

    name: str = "fiber-marker-20w"
    #: work area: lower-left corner and size of the galvo field on the work plane (mm)
    work_area_origin_mm: Point2 = (0.0, 0.0)
    work_area_size_mm: tuple[Positive, Positive] = (110.0, 110.0)
    #: the galvo mirror position; the default is 200 mm above the work area's centre
    galvo_position_mm: tuple[FiniteFloat, FiniteFloat, FiniteFloat] | None = None
    max_power_w: Positive = 20.0
    max_speed_mm_s: Positive = 2000.0
    #: laser-off travel moves between passes
    travel_speed_mm_s: Positive = 1000.0
    #: GRBL $30: the S value that means full power (max_power_w)
    spindle_max_s: Positive = 1000.0
    #: T_u: no pass may take the sheet maximum above this (°C). The temperature-gradient
    #: mechanism needs a cool sheet around the beam: as the bulk warms, the gradient and so
    #: the angle per pass fall below the calibration (measured with several seconds between
    #: passes). 100 °C keeps the sheet in that regime: with the default process one pass from
    #: ambient peaks at ~43 °C (fold) or ~41 °C (cut) at the model's scale, so a single pass
    #: is always feasible, while back-to-back passes on one line pass 100 °C (a cut within
    #: 7 passes, the crease of a freed 20 mm flap within 28): delays and order matter. It leaves
    #: 45 °C between what the planner allows and the hard limit for the model's error
    t_upper_c: FiniteFloat = 100.0
    #: T_l: the paper's resume level after a pause (°C), 30 °C under T_u as in the paper's
    #: hysteresis
    t_lower_c: FiniteFloat = 70.0
    #: hard limit: the controller stops the job when measured or predicted exceeds it (°C);
    #: below the camera's 150 °C saturation so that the camera can still see it crossed
    t_limit_c: FiniteFloat = 145.0
    marker: MarkerProfile = MarkerProfile()
    camera: CameraProfile = CameraProfile()
    guard: GuardProfile = GuardProfile()
    #: a stepper GRBL machine's kinematics (``[grbl]``); absent for a galvo, and then left out
    #: of the plan's copy of the profile, so galvo plans are unchanged
    grbl: GrblKinematics | None = None
    #: the LMC galvo board, when the marker is one (``lmc://``, ``sim-lmc://``); left out of the
    #: plan's copy of the profile when absent, so other plans are unchanged
    lmc: LmcProfile | None = None

    @model_serializer(mode="wrap")
    def _drop_absent_sections(self, handler: SerializerFunctionWrapHandler) -> dict[str, Any]:
        data: dict[str, Any] = handler(self)
        for section in ("grbl", "lmc"):
            if getattr(self, section) is None:
                data.pop(section, None)
        return data

    @property
    def lmc_profile(self) -> LmcProfile:
        """The ``[lmc]`` section, or its defaults when the profile has none."""
        return self.lmc if self.lmc is not None else LmcProfile()

    @model_validator(mode="after")
    def _thresholds(self) -> Machine:
        if not (self.t_lower_c < self.t_upper_c < self.t_limit_c):
            raise ValueError("thresholds must satisfy t_lower_c < t_upper_c < t_limit_c")
        if self.camera.url != "none" and self.t_limit_c >= self.camera.saturation_c:
            raise ValueError(
                "t_limit_c must be below camera.saturation_c: a saturated camera cannot see "
                "the sheet cross the hard limit"
            )
        return self

    @property
    def galvo(self) -> tuple[float, float, float]:
        if self.galvo_position_mm is not None:
            return self.galvo_position_mm
        (x0, y0), (w, h) = self.work_area_origin_mm, self.work_area_size_mm
        return (x0 + w / 2, y0 + h / 2, 200.0)


def load_fold_calibration(path: str | Path) -> FoldCalibration:
    """A fold calibration from a CSV of measured points: a header ``passes,angle_deg``, then
    one row per measurement (``#`` starts a comment line). Problems are :class:`InputError`.
    """
    path = Path(path)
    try:
        lines = path.read_text().splitlines()
    except OSError as e:
        raise InputError(f"{path}: cannot read fold calibration ({e.strerror})") from e
    except UnicodeDecodeError as e:
        raise InputError(f"{path}: fold calibration is not UTF-8 text") from e
    rows = [
        (n, [cell.strip() for cell in line.split(",")])
        for n, line in enumerate(lines, 1)
        if line.strip() and not line.lstrip().startswith("#")
    ]
    if not rows or [c.lower() for c in rows[0][1]] != ["passes", "angle_deg"]:
        raise InputError(f"{path}: fold calibration must start with the header passes,angle_deg")
    passes, angles = [], []
    for n, cells in rows[1:]:
        try:
            p, a = (float(c) for c in cells)
        except ValueError:
            raise InputError(f"{path}:{n}: expected two numbers 'passes,angle_deg'") from None
        passes.append(p)
        angles.append(a)
    try:
        return FoldCalibration(passes=passes, angle_deg=angles)
    except ValidationError as e:
        raise InputError(describe_validation_error(e, f"{path} (fold calibration)")) from e


def _load_toml(path: str | Path, model: type[StrictModel], what: str) -> StrictModel:
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except OSError as e:
        raise InputError(f"{path}: cannot read {what} profile ({e.strerror})") from e
    except UnicodeDecodeError as e:
        raise InputError(f"{path}: {what} profile is not UTF-8 text") from e
    except tomllib.TOMLDecodeError as e:
        raise InputError(f"{path}: not valid TOML ({e})") from e
    if model is Material and isinstance(data.get("fold_calibration"), str):
        csv_path = path.parent / data["fold_calibration"]
        data["fold_calibration"] = load_fold_calibration(csv_path).model_dump()
    lmc = data.get("lmc") if model is Machine else None
    if isinstance(lmc, dict) and isinstance(lmc.get("correction_file"), str):
        lmc["correction_file"] = str(path.parent / lmc["correction_file"])
    try:
        return model.model_validate(data)
    except ValidationError as e:
        raise InputError(describe_validation_error(e, f"{path} ({what} profile)")) from e


def load_material(path: str | Path | None) -> Material:
    """The material profile at ``path``, or the built-in default when ``path`` is None."""
    return Material() if path is None else _load_toml(path, Material, "material")  # type: ignore[return-value]


def load_machine(path: str | Path | None) -> Machine:
    """The machine profile at ``path``, or the built-in default when ``path`` is None."""
    return Machine() if path is None else _load_toml(path, Machine, "machine")  # type: ignore[return-value]
