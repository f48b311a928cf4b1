"""``laserfold export-job`` / ``export-gcode`` and ``laserfold simhw``: a marker's bytes and its simulator.

``export-job plan.json --marker-kind K -o FILE`` writes exactly the bytes a run of the plan
sends to a marker of kind ``K`` on the machine profile ``run`` would use (the plan turned into
motion blocks by :mod:`.plan_motion` and encoded by the backend's encoder from :mod:`.encoders`,
the one its driver streams with), plus a listing: those bytes decoded back to text, written to
``--listing FILE`` or beside the output as ``FILE.listing.txt``. The export checks the plan's
powers and speeds against the machine, not the rest of ``run``'s validation: it is for
inspection, and a plan ``run`` refuses sends nothing at all.
``export-gcode`` is the GRBL case, kept for other laser software: the same G-code bytes.
A resumed run sends the tail of the export, from the first command not yet executed.

``simhw`` runs the simulated GRBL device on its own and prints its pty path, so that a daemon
(or any GRBL sender) can connect to it as to a real controller.
"""

from __future__ import annotations

import signal
import sys
import threading
from pathlib import Path
from typing import Any

import typer

from laserfold.planner.errors import InputError

from .cli_common import JsonOption, command, emit

_MACHINE_HELP = "Machine profile TOML (default: the built-in profile, as for run)."


def _write_job(
    plan_file: Path,
    kind: str,
    output: Path,
    listing: Path | None,
    machine_file: Path | None,
    dry_run: bool,
) -> tuple[dict[str, Any], bytes]:
    """Encode and write; the result fields every export reports, and the bytes written."""
    from laserfold.planner.planfile import load_plan
    from laserfold.planner.profiles import load_machine

    from .encoders import encoder_for
    from .plan_motion import motion_blocks

    machine = load_machine(machine_file)
    encoder = encoder_for(kind, machine)
    plan = load_plan(plan_file)
    blocks = motion_blocks(plan.commands, machine, dry_run=dry_run)
    data = encoder.encode(blocks)
    written = [output]
    try:
        output.write_bytes(data)
        if listing is not None:
            listing.write_text(encoder.listing(blocks), encoding="utf-8", newline="\n")
            written.append(listing)
    except OSError as e:
        raise InputError(f"{e.filename}: cannot write ({e.strerror})") from None
    result = {
        "output": str(output),
        "listing": str(listing) if listing is not None else None,
        "marker_kind": kind,
        "commands": len(plan.commands),
        "bytes": len(data),
        "laser_on_s": round(sum(b.laser_on_s for b in blocks), 3),
        "dry_run": dry_run,
        "wrote": [str(p) for p in written],
    }
    return result, data


@command("export-job", help="Write the exact bytes a run sends to a marker, and their listing.")
def export_job(
    plan_file: Path = typer.Argument(..., help="plan.json"),
    marker_kind: str = typer.Option(
        "grbl",
        "--marker-kind",
        help="Marker wire format: grbl (G-code for GRBL 1.1) or lmc (list packets for a BJJCZ galvo board).",
    ),
    output: Path = typer.Option(..., "-o", "--output", help="File for the marker's bytes."),
    listing: Path = typer.Option(
        None, "--listing", help="File for the decoded listing (default: OUTPUT.listing.txt)."
    ),
    machine_file: Path = typer.Option(None, "--machine", help=_MACHINE_HELP),
    dry_run: bool = typer.Option(False, "--dry-run", help="Same motion with the beam off."),
    as_json: bool = JsonOption,
) -> None:
    listing = listing or output.with_name(output.name + ".listing.txt")
    result, _ = _write_job(plan_file, marker_kind, output, listing, machine_file, dry_run)
    emit(
        result,
        as_json,
        f"wrote {output} ({result['bytes']} bytes for {marker_kind}, "
        f"{result['laser_on_s']} s laser on) and {listing}",
    )


@command("export-gcode", help="Write a plan's G-code (GRBL 1.1 laser mode), as a run streams it.")
def export_gcode(
    plan_file: Path = typer.Argument(..., help="plan.json"),
    output: Path = typer.Option(..., "-o", "--output", help="G-code file to write."),
    listing: Path = typer.Option(None, "--listing", help="Also write the decoded listing here."),
    machine_file: Path = typer.Option(None, "--machine", help=_MACHINE_HELP),
    dry_run: bool = typer.Option(False, "--dry-run", help="Same motion with the beam off."),
    as_json: bool = JsonOption,
) -> None:
    result, data = _write_job(plan_file, "grbl", output, listing, machine_file, dry_run)
    result["lines"] = data.count(b"\n")
    emit(
        result,
        as_json,
        f"wrote {', '.join(result['wrote'])}: {result['bytes']} bytes, "
        f"{result['laser_on_s']} s laser on",
    )


@command("simhw", help="Run a simulated marker on its own and print where to reach it.")
def simhw(
    kind: str = typer.Option(
        "grbl",
        "--kind",
        help="grbl (a GRBL device on a pty) or lmc (an LMC board on a Unix socket, for "
        "sim-lmc://?connect=PATH).",
    ),
    options: str = typer.Option(
        "",
        "--options",
        "--url-options",
        help="sim URL options, e.g. 'time_scale=20&alarm_at=40&log=sim.jsonl'.",
    ),
    machine_file: Path = typer.Option(None, "--machine", help="Machine profile (TOML)."),
    seconds: float = typer.Option(
        0.0, "--seconds", help="Stop after this many seconds (0: run until signalled)."
    ),
    as_json: bool = JsonOption,
) -> None:
    from laserfold.planner.profiles import load_machine
    from laserfold.sim_hw.faults import parse_query
    from laserfold.sim_hw.grbl_device import GrblDevice

    if seconds < 0:
        raise InputError(f"--seconds must be >= 0, not {seconds}")
    machine = load_machine(machine_file)
    if kind == "lmc":
        _simhw_lmc(options, machine, seconds, as_json)
        return
    if kind != "grbl":
        raise InputError(f"--kind must be grbl or lmc, not {kind!r}")
    sim = parse_query(options.lstrip("?"))
    device = GrblDevice(
        sim,
        max_power_w=machine.max_power_w,
        spindle_max_s=machine.spindle_max_s,
        rapid_mm_s=machine.travel_speed_mm_s,
        kinematics=machine.grbl,
    )
    port = device.start()
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    emit(
        {"port": port, "time_scale": sim.time_scale, "baud": sim.baud, "log": sim.log},
        as_json,
        port,
    )
    sys.stdout.flush()
    stop.wait(seconds if seconds > 0 else None)
    device.close(drain_timeout_s=5.0)
    if not as_json:
        print(f"simhw stopped; {len(device.violations)} protocol violations", file=sys.stderr)


def _simhw_lmc(options: str, machine: Any, seconds: float, as_json: bool) -> None:
    """An LMC board on a Unix socket until signalled (its lists run to their end first)."""
    import tempfile

    from laserfold.sim_hw.clock import SimClock
    from laserfold.sim_hw.lmc_device import parse_sim_lmc_url
    from laserfold.sim_hw.lmc_remote import BoardServer

    from .marker_urls import lmc_board

    sim = parse_sim_lmc_url("sim-lmc://?" + options.lstrip("?"))
    board = lmc_board(sim, machine, SimClock(sim.time_scale))
    path = str(Path(tempfile.mkdtemp(prefix="laserfold-lmc-")) / "board.sock")
    board.start()
    server = BoardServer(board, path)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    url = f"sim-lmc://?connect={path}"
    emit({"url": url, "socket": path, "time_scale": sim.time_scale, "log": sim.log}, as_json, url)
    sys.stdout.flush()
    stop.wait(seconds if seconds > 0 else None)
    server.close()
    board.close(drain_timeout_s=5.0)
    if not as_json:
        print(f"simhw stopped; {len(board.violations)} protocol violations", file=sys.stderr)
