"""Marker kind → the encoder of its wire format: what ``export-job`` writes and a run sends.

A backend's driver and the export use the one encoder this registry makes for a machine, so an
export is the bytes of a run by construction (tested against what the simulated device
received). A new backend registers a factory here, one entry in :data:`ENCODERS` that imports
its module lazily (the CLI lists the kinds without loading every backend); a kind that is not
registered is not offered.
"""

from __future__ import annotations

from collections.abc import Callable

from laserfold.hw.gcode import GrblEncoder
from laserfold.hw.interfaces import BlockEncoder
from laserfold.planner.errors import InputError
from laserfold.planner.profiles import Machine


def grbl_encoder(machine: Machine) -> GrblEncoder:
    """G-code for GRBL 1.1 in laser mode, S scaled by ``$30`` = the profile's ``spindle_max_s``."""
    return GrblEncoder(max_power_w=machine.max_power_w, spindle_max_s=machine.spindle_max_s)


def lmc_encoder(machine: Machine) -> BlockEncoder:
    """List packets for a BJJCZ LMC galvo board, from the profile's ``[lmc]`` section."""
    from .marker_urls import LmcExportEncoder

    return LmcExportEncoder(machine)


ENCODERS: dict[str, Callable[[Machine], BlockEncoder]] = {"grbl": grbl_encoder, "lmc": lmc_encoder}


def marker_kinds() -> list[str]:
    return sorted(ENCODERS)


def encoder_for(kind: str, machine: Machine) -> BlockEncoder:
    """The encoder of marker ``kind`` for ``machine``; :class:`InputError` for an unknown kind."""
    factory = ENCODERS.get(kind)
    if factory is None:
        raise InputError(f"marker kind {kind!r}: expected one of {', '.join(marker_kinds())}")
    return factory(machine)
