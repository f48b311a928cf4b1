"""``laserfold export-gcode`` and ``laserfold simhw``: the marker's G-code and its simulator.

``export-gcode`` writes exactly the G-code a run streams (:mod:`.plan_gcode`), for inspection
or for other laser software. ``simhw`` runs the simulated GRBL device on its own and prints its
pty path, so that a daemon (or any GRBL sender) can connect to it as to a real controller.
"""

from __future__ import annotations

import signal
import sys
import threading
from pathlib import Path

import typer

from laserfold.planner.errors import InputError

from .cli_common import JsonOption, command, emit


@command("export-gcode", help="Write a plan's G-code (GRBL 1.1 laser mode) to a file.")
def export_gcode(
    plan_file: Path = typer.Argument(..., help="plan.json"),
    output: Path = typer.Option(..., "-o", "--output", help="G-code file to write."),
    dry_run: bool = typer.Option(False, "--dry-run", help="Same motion with the beam off."),
    as_json: bool = JsonOption,
) -> None:
    from laserfold.planner.planfile import load_plan

    from .plan_gcode import blocks_for_plan, program_text

    plan = load_plan(plan_file)
    text = program_text(plan, dry_run=dry_run)
    try:
        output.write_text(text, newline="\n")
    except OSError as e:
        raise InputError(f"{output}: cannot write G-code ({e.strerror})") from None
    blocks = blocks_for_plan(plan, dry_run=dry_run)
    result = {
        "output": str(output),
        "commands": len(plan.commands),
        "lines": text.count("\n"),
        "bytes": len(text.encode("ascii")),
        "laser_on_s": round(sum(b.laser_on_s for b in blocks), 3),
        "dry_run": dry_run,
    }
    emit(
        result,
        as_json,
        f"wrote {output}: {result['lines']} lines, {result['laser_on_s']} s laser on",
    )


@command("simhw", help="Run the simulated GRBL marker on a pty and print its path.")
def simhw(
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

    sim = parse_query(options.lstrip("?"))
    if seconds < 0:
        raise InputError(f"--seconds must be >= 0, not {seconds}")
    machine = load_machine(machine_file)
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
