"""Marker URLs → a :class:`Marker` and the clock its event times are in.

- ``sim://?time_scale=20&alarm_at=40`` starts a simulated GRBL device in this process (its own
  threads, on a real pseudo terminal) and connects the real driver to it; the clock returned is
  the device's :class:`SimClock` (machine seconds), to be shared with the simulated camera.
  The returned marker has ``.device`` (the :class:`GrblDevice`) so that the simulated camera's
  world can subscribe to what it executes: ``marker.device.add_listener(world.on_record)``.
- a device path (``/dev/ttyUSB0``, ``COM3``) or a pyserial URL (``socket://host:port``,
  ``rfc2217://host:port``, ``spy://…``, ``loop://``) opens a real controller through
  ``serial.serial_for_url``; the clock is ``time.monotonic``.

A malformed URL or an unknown option is an :class:`InputError` naming it; nothing is opened.
"""

from __future__ import annotations

import re
import time
from collections.abc import Callable
from typing import NamedTuple
from urllib.parse import urlsplit

from laserfold.hw.grbl import GrblMarker
from laserfold.hw.interfaces import Marker
from laserfold.planner.errors import InputError
from laserfold.planner.profiles import Machine
from laserfold.sim_hw.clock import SimClock
from laserfold.sim_hw.faults import parse_sim_url
from laserfold.sim_hw.grbl_device import GrblDevice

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
            encoder=grbl_encoder(machine),
        )
        self.device = device

    def shutdown(self) -> None:
        super().shutdown()
        # queued motion (after a drop or a stall) runs out first, as it would on hardware
        self.device.close(drain_timeout_s=10.0)


def check_marker_url(url: str) -> None:
    """Raise :class:`InputError` unless ``url`` is a marker URL this module can open."""
    if url.startswith("sim:"):
        parse_sim_url(url)
        return
    if url.startswith("/") or re.fullmatch(r"COM\d+", url):
        return
    parts = urlsplit(url)
    if parts.scheme not in _PYSERIAL_SCHEMES:
        raise InputError(
            f"marker URL {url!r}: expected sim://?…, a device path or a pyserial URL "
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
    if url.startswith("sim:"):
        options = parse_sim_url(url)
        if clock is not None and not (
            isinstance(clock, SimClock) and clock.time_scale == options.time_scale
        ):
            raise InputError(
                f"marker URL {url!r} runs at time_scale={options.time_scale:g}; the clock "
                "given must be a SimClock with that time scale"
            )
        device = GrblDevice(
            options,
            clock=clock if isinstance(clock, SimClock) else SimClock(options.time_scale),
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
        encoder=grbl_encoder(machine),
    )
    return OpenedMarker(driver, clock)
