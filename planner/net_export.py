"""Drawings of a net for people and laser software: SVG at true scale, DXF with CUT and FOLD.

Seen from the laser, a positive crease (the child lifts toward the beam) is a valley fold and
a negative one a mountain fold; the SVG draws them in different styles, as origami diagrams
do. Both drawings are in sheet millimetres, y up, exactly as the net file and the plan.
"""

from __future__ import annotations

import math
from pathlib import Path
from xml.sax.saxutils import escape

import ezdxf
import numpy as np
from ezdxf import units

from .errors import InputError
from .netfile import Net

#: blank sheet drawn around the net in the SVG (mm)
SVG_MARGIN_MM = 5.0
STYLE_CUT = 'stroke="#000000" stroke-width="0.25"'
STYLE_VALLEY = 'stroke="#1f5fd0" stroke-width="0.25" stroke-dasharray="2 1"'
STYLE_MOUNTAIN = 'stroke="#d0301f" stroke-width="0.25" stroke-dasharray="2 0.6 0.4 0.6"'


def net_svg(net: Net) -> str:
    """The net as an SVG document whose user unit is one millimetre."""
    points = np.array([p for f in net.faces for p in f.polygon])
    lo = points.min(axis=0) - SVG_MARGIN_MM
    hi = points.max(axis=0) + SVG_MARGIN_MM
    width, height = hi - lo
    # SVG's y axis points down: mirror about the box so the drawing keeps the sheet's y up
    flip = f"matrix(1 0 0 -1 {-lo[0]:.6g} {hi[1]:.6g})"
    out = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{width:.3f}mm" height="{height:.3f}mm" '
        f'viewBox="0 0 {width:.3f} {height:.3f}">',
        f"<title>{escape(net.name)}: cut (solid), valley (dashed), mountain (dash-dot)</title>",
        f'<g transform="{flip}" fill="none" stroke-linecap="round">',
    ]
    for face in net.faces:
        path = " ".join(f"{x:.4f},{y:.4f}" for x, y in face.polygon)
        out.append(f'<polygon points="{path}" fill="#eef2f7" stroke="none"/>')
    for cut in net.cuts:
        out.append(_line(cut.segment, STYLE_CUT))
    for crease in net.scanned_creases():
        style = STYLE_VALLEY if crease.target_angle > 0 else STYLE_MOUNTAIN
        out.append(
            _line(
                crease.segment,
                style,
                f"crease {crease.id}: {math.degrees(crease.target_angle):.2f}°",
            )
        )
    out += ["</g>", "</svg>"]
    return "\n".join(out) + "\n"


def _line(segment: tuple, style: str, title: str | None = None) -> str:
    (x1, y1), (x2, y2) = segment
    body = f"<title>{escape(title)}</title>" if title else ""
    return f'<line x1="{x1:.4f}" y1="{y1:.4f}" x2="{x2:.4f}" y2="{y2:.4f}" {style}>{body}</line>'


def write_svg(net: Net, path: str | Path) -> None:
    _write(Path(path), net_svg(net))


def write_dxf(net: Net, path: str | Path) -> None:
    """A DXF in millimetres: cuts on layer CUT, scanned creases on layer FOLD."""
    doc = ezdxf.new("R2010", setup=True)
    doc.units = units.MM
    doc.layers.add("CUT", color=1)
    doc.layers.add("FOLD", color=5, linetype="DASHED")
    msp = doc.modelspace()
    for cut in net.cuts:
        msp.add_line(cut.segment[0], cut.segment[1], dxfattribs={"layer": "CUT"})
    for crease in net.scanned_creases():
        msp.add_line(crease.segment[0], crease.segment[1], dxfattribs={"layer": "FOLD"})
    path = Path(path)
    try:
        doc.saveas(path)
    except OSError as e:
        raise InputError(f"{path}: cannot write DXF ({e.strerror})") from e


def _write(path: Path, text: str) -> None:
    try:
        path.write_text(text)
    except OSError as e:
        raise InputError(f"{path}: cannot write ({e.strerror})") from e
