"""``laserfold models`` and ``laserfold net``: the built-in models and the unfolder."""

from __future__ import annotations

import time
from pathlib import Path

import typer

from laserfold.planner.errors import InputError

from .cli_common import JsonOption, command, emit


@command("models")
def models(json_out: bool = JsonOption) -> None:
    """List the built-in models (usable wherever a mesh file is)."""
    from laserfold.planner.catalogue import CATALOGUE

    rows = [{"name": m.name, "faces": m.faces, "description": m.description} for m in CATALOGUE]
    width = max(len(r["name"]) for r in rows)
    human = "\n".join(
        f"{r['name']:<{width}}  {r['faces']:>4} faces  {r['description']}" for r in rows
    )
    emit({"models": rows}, json_out, human)


@command("net")
def net(
    model: str = typer.Argument(
        ..., help="A built-in model name or a mesh file (STL, OBJ, PLY, OFF, GLB)."
    ),
    output: Path | None = typer.Option(
        None, "-o", "--output", help="The net file to write (net.json); optional with --svg/--dxf."
    ),
    svg: Path | None = typer.Option(
        None, "--svg", help="Also draw the net as SVG (mm, true scale)."
    ),
    dxf: Path | None = typer.Option(
        None, "--dxf", help="Also write a DXF with layers CUT and FOLD."
    ),
    machine_file: Path | None = typer.Option(None, "--machine", help="Machine profile (TOML)."),
    json_out: bool = JsonOption,
) -> None:
    """Unfold a mesh into a single-piece, non-overlapping, laser-formable net."""
    from laserfold.planner.net_export import write_dxf, write_svg
    from laserfold.planner.netfile import save_net
    from laserfold.planner.profiles import load_machine
    from laserfold.planner.unfold import net_for, net_summary

    if output is None and svg is None and dxf is None:
        raise InputError("nothing to write: give -o/--output net.json, --svg or --dxf")
    machine = load_machine(machine_file)
    started = time.perf_counter()
    result = net_for(model, machine)
    seconds = time.perf_counter() - started
    written = []
    if output is not None:
        try:
            save_net(result, output)
        except OSError as e:
            raise InputError(f"{output}: cannot write the net ({e.strerror})") from e
        written.append(output)
    if svg is not None:
        write_svg(result, svg)
        written.append(svg)
    if dxf is not None:
        write_dxf(result, dxf)
        written.append(dxf)
    summary = {
        **net_summary(result),
        "seconds": round(seconds, 3),
        "output": None if output is None else str(output),
        "written": [str(w) for w in written],
    }
    human = (
        f"{summary['name']}: {summary['faces']} faces, {summary['creases']} creases, "
        f"cut {summary['cut_length_mm']:.1f} mm, tree depth {summary['tree_depth']}, "
        f"narrowest face {summary['narrowest_face_mm']:g} mm, "
        f"{summary['size_mm'][0]:.1f} x {summary['size_mm'][1]:.1f} mm ({seconds:.2f} s)\n"
        f"wrote {', '.join(map(str, written))}"
    )
    emit(summary, json_out, human)
