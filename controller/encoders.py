"""Marker kind → the encoder of its wire format: what ``export-job`` writes and a run sends.

A backend's driver and the export use the one encoder this registry makes for a machine, so an
export is the bytes of a run by construction (tested against what the simulated device
received). A new backend registers a factory here, one entry in :data:`ENCODERS` that imports
its module lazily (the CLI lists the kinds without loading every backend); a kind that is not
registered is not offered.

A backend may also register a check of the plan against what ``connect`` found (its
:data:`CONNECT_CHECKS` entry), run by the executor before the first block: the device's limits
are the backend's business, so the executor stays the same for every kind. GRBL's reads the
firmware's ``$110``-``$121`` rates and accelerations; an LMC board has no motion settings to
read (its speed and power limits are the encoder's, refused block by block before any byte).
"""

from __future__ import annotations

from collections.abc import Callable

from laserfold.hw.gcode import GrblEncoder
from laserfold.hw.interfaces import BlockEncoder, MarkerInfo
from laserfold.planner.errors import InputError
from laserfold.planner.planfile import Plan
from laserfold.planner.profiles import Machine


def grbl_encoder(machine: Machine) -> GrblEncoder:
    """G-code for GRBL 1.1 in laser mode, S scaled by ``$30`` = the profile's ``spindle_max_s``."""
    return GrblEncoder(max_power_w=machine.max_power_w, spindle_max_s=machine.spindle_max_s)


def lmc_encoder(machine: Machine) -> BlockEncoder:
    """List packets for a BJJCZ LMC galvo board, from the profile's ``[lmc]`` section."""
    from .marker_urls import LmcExportEncoder

    return LmcExportEncoder(machine)


ENCODERS: dict[str, Callable[[Machine], BlockEncoder]] = {"grbl": grbl_encoder, "lmc": lmc_encoder}


def grbl_connect_check(plan: Plan, info: MarkerInfo) -> None:
    """Refuse a plan the firmware's ``$$`` rates and accelerations cannot run as planned."""
    from .firmware_motion import check_firmware_motion

    check_firmware_motion(plan, info.details.get("settings", {}))


CONNECT_CHECKS: dict[str, Callable[[Plan, MarkerInfo], None]] = {"grbl": grbl_connect_check}


def marker_kinds() -> list[str]:
    return sorted(ENCODERS)


def encoder_for(kind: str, machine: Machine) -> BlockEncoder:
    """The encoder of marker ``kind`` for ``machine``; :class:`InputError` for an unknown kind."""
    factory = ENCODERS.get(kind)
    if factory is None:
        raise InputError(f"marker kind {kind!r}: expected one of {', '.join(marker_kinds())}")
    return factory(machine)


def check_connected(kind: str, plan: Plan, info: MarkerInfo) -> None:
    """The ``kind`` backend's check of ``plan`` against the connected device (``info``);
    :class:`InputError` naming what the device cannot do. A kind without one passes."""
    check = CONNECT_CHECKS.get(kind)
    if check is not None:
        check(plan, info)
