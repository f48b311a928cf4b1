"""Marker URLs → a :class:`Marker` and the clock its event times are in.

- ``sim://?time_scale=20&alarm_at=40`` starts a simulated GRBL device in this process (its own
  threads, on a real pseudo terminal) and connects the real driver to it; the clock returned is
  the device's :class:`SimClock` (machine seconds), to be shared with the simulated camera.
  The returned marker has ``.device`` (the :class:`GrblDevice`) so that the simulated camera's
  world can subscribe to what it executes: ``marker.device.add_listener(world.on_record)``.
- ``lmc://`` (the first BJJCZ LMC board on USB), ``lmc://?serial=S`` or
  ``lmc://?bus=B&address=A`` opens a galvo board through pyusb (:mod:`laserfold.hw.lmc`); the
  clock is ``time.monotonic``. The machine profile's ``[lmc]`` section describes the lens and
  the source; its correction file is read here, so a missing or malformed one is an
  :class:`InputError` before anything is opened.
- ``sim-lmc://?time_scale=20&unplug_at=5`` starts a simulated LMC board in this process
  (:mod:`laserfold.sim_hw.lmc_device`) behind a pyusb-shaped device object and connects the
  same backend to it; like ``sim://`` it returns the board's :class:`SimClock` and the marker
  has ``.device`` for the simulated camera's world.
- a device path (``/dev/ttyUSB0``, ``COM3``) or a pyserial URL (``socket://host:port``,
  ``rfc2217://host:port``, ``spy://…``, ``loop://``) opens a real controller through
  ``serial.serial_for_url``; the clock is ``time.monotonic``.

A malformed URL or an unknown option is an :class:`InputError` naming it; nothing is opened.
"""

from __future__ import annotations

import re
import time
from collections.abc import Callable, Sequence
from typing import NamedTuple
from urllib.parse import parse_qsl, urlsplit

from laserfold.hw.grbl import GrblMarker
from laserfold.hw.interfaces import Marker, MotionBlock
from laserfold.hw.lmc import LmcMarker, release_usb_device, usb_marker_device
from laserfold.hw.lmc_encoder import LmcEncoder, LmcSettings
from laserfold.hw.lmc_field import CorrectionError, CorrectionTable, GalvoField, load_correction
from laserfold.planner.errors import InputError
from laserfold.planner.planfile import Plan
from laserfold.planner.profiles import Machine
from laserfold.sim_hw.clock import SimClock
from laserfold.sim_hw.faults import parse_sim_url
from laserfold.sim_hw.grbl_device import GrblDevice
from laserfold.sim_hw.lmc_device import LmcBoard, LmcSimOptions, parse_sim_lmc_url

from .encoders import grbl_encoder

Clock = Callable[[], float]

_PYSERIAL_SCHEMES = {"socket", "rfc2217", "spy", "loop", "hwgrep", "alt"}
_HOST_PORT = re.compile(r"^[A-Za-z0-9_.\-\[\]:]+:\d{1,5}$")


class OpenedMarker(NamedTuple):
    marker: Marker
    clock: Clock


class SimulatedGrblMarker(GrblMarker):
    """The driver bound to the in-process device it talks to; shutdown stops both."""

    def __init__(self, device: GrblDevice, machine: Machine) -> None:
        profile = machine.marker
        super().__init__(
            device.port,
            clock=device.clock,
            baud=device.options.baud,
            status_hz=profile.status_hz,
            max_queued_laser_s=profile.max_queued_laser_s,
            stall_timeout_s=profile.reply_timeout_s,
            encoder=grbl_encoder(machine),
        )
        self.device = device

    def shutdown(self) -> None:
        super().shutdown()
        # queued motion (after a drop or a stall) runs out first, as it would on hardware
        self.device.close(drain_timeout_s=10.0)


class SimulatedLmcMarker(LmcMarker):
    """The LMC backend bound to the in-process board it talks to; shutdown powers both off."""

    def __init__(self, board: LmcBoard, machine: Machine) -> None:
        super().__init__(
            "sim-lmc://",
            lambda: board.usb,
            lmc_encoder(machine),
            correction=lmc_correction(machine),
            clock=board.clock,
            time_scale=board.clock.time_scale,
            status_hz=machine.lmc_profile.status_hz,
        )
        self.device = board

    def shutdown(self) -> None:
        super().shutdown()
        # the list on the board runs out first, as it would on hardware
        self.device.close(drain_timeout_s=10.0)


def _sim_clock(url: str, time_scale: float, clock: Clock | None) -> SimClock:
    """The simulated device's clock: the one given (a camera made earlier shares it), which must
    run at the URL's time scale, or a new one."""
    if clock is None:
        return SimClock(time_scale)
    if not (isinstance(clock, SimClock) and clock.time_scale == time_scale):
        raise InputError(
            f"marker URL {url!r} runs at time_scale={time_scale:g}; the clock given must be a "
            "SimClock with that time scale"
        )
    return clock


def lmc_board(options: LmcSimOptions, machine: Machine, clock: SimClock) -> LmcBoard:
    """A simulated LMC board wired as the machine's (lens field, source power, port bits)."""
    return LmcBoard(
        options,
        field=lmc_field(machine),
        rated_power_w=machine.max_power_w,
        laser_bit=machine.lmc_profile.laser_bit,
        light_bit=machine.lmc_profile.light_bit,
        clock=clock,
    )


def _served_lmc(url: str, path: str, machine: Machine) -> OpenedMarker:
    """The backend on a board served by ``simhw --kind lmc``, with a clock at its rate."""
    import usb.core

    from laserfold.sim_hw.lmc_remote import RemoteLmcDevice

    try:
        probe = RemoteLmcDevice(path)
    except usb.core.USBError as e:
        raise InputError(f"marker URL {url!r}: {e}") from None
    probe.close()
    clock = SimClock(probe.time_scale)
    lmc = LmcMarker(
        url,
        lambda: RemoteLmcDevice(path),
        lmc_encoder(machine),
        correction=lmc_correction(machine),
        clock=clock,
        time_scale=clock.time_scale,
        status_hz=machine.lmc_profile.status_hz,
        release_device=lambda device: device.close(),
    )
    return OpenedMarker(lmc, clock)


def lmc_field(machine: Machine) -> GalvoField:
    """The lens field of the machine's LMC board; :class:`InputError` when the work area does
    not fit inside it."""
    profile = machine.lmc_profile
    (x0, y0), (w, h) = machine.work_area_origin_mm, machine.work_area_size_mm
    centre = profile.centre_mm if profile.centre_mm is not None else (x0 + w / 2, y0 + h / 2)
    field = GalvoField(
        profile.lens_field_mm,
        (centre[0], centre[1]),
        profile.swap_xy,
        profile.flip_x,
        profile.flip_y,
    )
    for corner in ((x0, y0), (x0 + w, y0), (x0, y0 + h), (x0 + w, y0 + h)):
        try:
            field.to_units(*corner)
        except ValueError:
            raise InputError(
                f"machine {machine.name}: the work area corner {corner} mm is outside the "
                f"{profile.lens_field_mm:g} mm lens field of [lmc] (centred on {centre} mm)"
            ) from None
    return field


def lmc_encoder(machine: Machine) -> LmcEncoder:
    """List packets for the machine's LMC board (``[lmc]`` and the machine's limits)."""
    p = machine.lmc_profile
    settings = LmcSettings(
        field=lmc_field(machine),
        rated_power_w=machine.max_power_w,
        travel_speed_mm_s=machine.travel_speed_mm_s,
        max_queued_laser_s=machine.marker.max_queued_laser_s,
        frequency_khz=p.frequency_khz,
        pulse_width_ns=p.pulse_width_ns,
        laser_on_delay_us=p.laser_on_delay_us,
        laser_off_delay_us=p.laser_off_delay_us,
        polygon_delay_us=p.polygon_delay_us,
        jump_delay_us=p.jump_delay_us,
        laser_bit=p.laser_bit,
        light_bit=p.light_bit,
    )
    try:
        return LmcEncoder(settings)
    except ValueError as e:
        raise InputError(f"machine {machine.name}: {e}") from None


def lmc_correction(machine: Machine) -> CorrectionTable | None:
    """The ``[lmc]`` correction table, read now; a missing or malformed file is an InputError."""
    path = machine.lmc_profile.correction_file
    if path is None:
        return None
    try:
        return load_correction(path)
    except CorrectionError as e:
        raise InputError(str(e)) from None


_LMC_QUERY: tuple[set[str], ...] = ({"serial"}, {"bus", "address"}, set())


def _lmc_query(url: str) -> dict[str, str]:
    parts = urlsplit(url)
    if parts.netloc or parts.path not in ("", "/") or parts.fragment:
        raise InputError(
            f"malformed LMC URL {url!r}: lmc://, lmc://?serial=S or lmc://?bus=B&address=A"
        )
    try:
        query = dict(parse_qsl(parts.query, strict_parsing=bool(parts.query)))
    except ValueError:
        raise InputError(f"malformed LMC URL {url!r}: options go in the query") from None
    if set(query) not in _LMC_QUERY:
        raise InputError(
            f"LMC URL {url!r}: expected lmc://, lmc://?serial=S or lmc://?bus=B&address=A"
        )
    return query


def marker_kind(url: str) -> str:
    """The wire format a marker URL speaks: ``lmc`` or ``grbl``."""
    return "lmc" if url.startswith(("lmc:", "sim-lmc:")) else "grbl"


def check_marker_url(url: str) -> None:
    """Raise :class:`InputError` unless ``url`` is a marker URL this module can open."""
    if url.startswith("sim:"):
        parse_sim_url(url)
        return
    if url.startswith("sim-lmc:"):
        parse_sim_lmc_url(url)
        return
    if url.startswith("lmc:"):
        _lmc_query(url)
        return
    if url.startswith("/") or re.fullmatch(r"COM\d+", url):
        return
    parts = urlsplit(url)
    if parts.scheme not in _PYSERIAL_SCHEMES:
        raise InputError(
            f"marker URL {url!r}: expected sim://?…, sim-lmc://?…, lmc://, a device path or a "
            "pyserial URL "
            f"({', '.join(sorted(s + '://' for s in _PYSERIAL_SCHEMES))})"
        )
    if parts.scheme in ("socket", "rfc2217") and not _HOST_PORT.match(parts.netloc):
        raise InputError(f"marker URL {url!r}: expected {parts.scheme}://HOST:PORT")


def open_marker(url: str, machine: Machine, clock: Clock | None = None) -> OpenedMarker:
    """The marker at ``url`` (not yet connected) and the clock its events are stamped with.

    For ``sim://`` a given ``clock`` must be a :class:`SimClock` with the URL's time scale (so
    a camera made earlier shares it); without one the device makes its own.
    """
    check_marker_url(url)
    if url.startswith("sim-lmc:"):
        lmc_options = parse_sim_lmc_url(url)
        if lmc_options.connect is not None:
            return _served_lmc(url, lmc_options.connect, machine)
        board = lmc_board(lmc_options, machine, _sim_clock(url, lmc_options.time_scale, clock))
        marker = SimulatedLmcMarker(board, machine)
        board.start()
        return OpenedMarker(marker, board.clock)
    if url.startswith("lmc:"):
        clock = clock or time.monotonic
        lmc = LmcMarker(
            url,
            usb_marker_device(_lmc_query(url)),
            lmc_encoder(machine),
            correction=lmc_correction(machine),
            clock=clock,
            status_hz=machine.lmc_profile.status_hz,
            release_device=release_usb_device,
        )
        return OpenedMarker(lmc, clock)
    if url.startswith("sim:"):
        options = parse_sim_url(url)
        device = GrblDevice(
            options,
            clock=_sim_clock(url, options.time_scale, clock),
            max_power_w=machine.max_power_w,
            spindle_max_s=machine.spindle_max_s,
            rapid_mm_s=machine.travel_speed_mm_s,
            kinematics=machine.grbl,
        )
        device.start()
        return OpenedMarker(SimulatedGrblMarker(device, machine), device.clock)
    clock = clock or time.monotonic
    profile = machine.marker
    driver = GrblMarker(
        url,
        clock=clock,
        baud=profile.baud,
        status_hz=profile.status_hz,
        max_queued_laser_s=profile.max_queued_laser_s,
        stall_timeout_s=profile.reply_timeout_s,
        encoder=grbl_encoder(machine),
    )
    return OpenedMarker(driver, clock)


class LmcExportEncoder:
    """The machine's LMC encoder for ``export-job``: what the board cannot run is an
    :class:`InputError` naming the block, as for a run (:func:`check_plan_for_marker`)."""

    kind = "lmc"

    def __init__(self, machine: Machine) -> None:
        self._encoder = lmc_encoder(machine)

    def encode(self, blocks: Sequence[MotionBlock]) -> bytes:
        try:
            return self._encoder.encode(blocks)
        except ValueError as e:
            raise InputError(f"the LMC board cannot run this plan: {e}") from None

    def listing(self, blocks: Sequence[MotionBlock]) -> str:
        return self._encoder.listing(blocks)


def check_plan_for_marker(plan: Plan, machine: Machine) -> None:
    """The checks that depend on the marker's wire format, before a byte is sent: for an LMC
    board (``lmc://``, ``sim-lmc://``) the lens field holds the work area, the correction file
    reads, and every block encodes (speeds and powers the board can express, marks within the
    laser bound). :class:`InputError` names the first problem; GRBL has nothing to add here."""
    if marker_kind(machine.marker.url) != "lmc":
        return
    from .plan_motion import motion_blocks

    lmc_correction(machine)
    LmcExportEncoder(machine).encode(motion_blocks(plan.commands, machine))
