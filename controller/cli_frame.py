"""``laserfold frame``: show the operator where the part will be, with the beam off.

The path is the net's outline (the outer boundary of its faces) or, with ``--box``, its bounding
box, traced for ``--seconds``. On an LMC galvo board it is traced with the red aiming light:
jumps with the light's port bit on and the laser-enable bit off (:meth:`LmcMarker.aim`). A GRBL
controller has no aiming light: the same path runs as laser-off moves (``G1`` at ``S0`` with the
spindle off, ``M5``), so a machine with a pointer diode on the head, or an operator watching the
gantry, can place the sheet; nothing is marked either way.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import typer

from laserfold.planner.errors import InputError

from .cli_common import JsonOption, command, emit, fail


def outline(plan_net: object, box: bool) -> list[tuple[float, float]]:
    """The closed path to trace (first point repeated last), in sheet mm."""
    from shapely.geometry import Polygon
    from shapely.ops import unary_union

    faces = [Polygon(f.polygon) for f in plan_net.faces]  # type: ignore[attr-defined]
    shape = unary_union(faces).buffer(0)
    if box or shape.geom_type != "Polygon":
        x0, y0, x1, y1 = shape.bounds
        return [(x0, y0), (x1, y0), (x1, y1), (x0, y1), (x0, y0)]
    return [(float(x), float(y)) for x, y in shape.exterior.coords]


@command("frame")
def frame_cmd(
    plan_file: Path = typer.Argument(..., help="The plan whose part to frame."),
    marker: str = typer.Option(
        None, "--marker", help="Marker URL (default: the machine profile's)."
    ),
    machine_file: Path = typer.Option(None, "--machine", help="Machine profile TOML."),
    seconds: float = typer.Option(10.0, "--seconds", help="How long to keep tracing."),
    box: bool = typer.Option(False, "--box", help="Trace the bounding box, not the outline."),
    as_json: bool = JsonOption,
) -> None:
    """Trace the part's outline with the aiming light (LMC) or laser-off moves (GRBL)."""
    from laserfold.hw.interfaces import Mark, MarkerError, MarkerEventKind, MotionBlock, Travel
    from laserfold.hw.lmc import LmcMarker
    from laserfold.planner.planfile import load_plan
    from laserfold.planner.profiles import load_machine

    from .marker_urls import open_marker

    if not (0 < seconds <= 600):
        raise InputError(f"--seconds must be within 0..600, not {seconds:g}")
    plan = load_plan(plan_file)
    machine = load_machine(machine_file)
    url = marker or machine.marker.url
    path = outline(plan.net, box)
    length = sum(math.dist(a, b) for a, b in zip(path, path[1:], strict=False))
    opened = open_marker(url, machine)
    device = opened.marker
    try:
        device.connect()
        if isinstance(device, LmcMarker):
            speed = machine.lmc_profile.light_speed_mm_s
            loops = max(1, math.ceil(seconds / (length / speed)))
            device.aim(path, speed, loops)
            how = "aiming light"
            deadline = time.monotonic() + 2 * seconds / getattr(opened.clock, "time_scale", 1.0) + 5
            while not device.idle():
                if time.monotonic() > deadline:
                    raise MarkerError("the board did not finish tracing the outline")
                for ev in device.events(0.05):
                    if ev.kind is MarkerEventKind.FAULT:
                        raise MarkerError(ev.detail)
        else:
            speed = min(machine.travel_speed_mm_s, machine.max_speed_mm_s)
            loops = max(1, math.ceil(seconds / (length / speed)))
            moves = (Travel(*path[0]), *(Mark(x, y, 0.0, speed) for x, y in path[1:]))
            for k in range(loops):
                device.submit(MotionBlock(k, moves, 0.0))
            how = "laser-off moves (S0, M5)"
            done = 0
            while done < loops:
                for ev in device.events(0.2):
                    if ev.kind is MarkerEventKind.FAULT:
                        raise MarkerError(ev.detail)
                    if ev.kind is MarkerEventKind.FINISHED:
                        done += 1
    except MarkerError as e:
        raise fail(f"frame: {e}", 1) from None
    finally:
        device.shutdown()
    emit(
        {
            "marker": url,
            "outline_mm": path,
            "loops": loops,
            "length_mm": length,
            "traced_with": how,
        },
        as_json,
        f"traced the {'bounding box' if box else 'outline'} of {plan_file} ({length:.0f} mm) "
        f"{loops} times with {how} on {url}",
    )
