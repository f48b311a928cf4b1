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
#: one row of the legend under the drawing (mm)
_LEGEND_ROW_MM = 4.0
STYLE_CUT = 'stroke="#000000" stroke-width="0.25"'
STYLE_VALLEY = 'stroke="#1f5fd0" stroke-width="0.25" stroke-dasharray="2 1"'
STYLE_MOUNTAIN = 'stroke="#d0301f" stroke-width="0.25" stroke-dasharray="2 0.6 0.4 0.6"'
#: each face outlined in its own colour, so laser software imports faces as lines on a layer
#: of their own (LightBurn assigns layers by colour), to use or to switch off
STYLE_FACE = 'fill="#eef2f7" stroke="#9aa5b1" stroke-width="0.1"'
STYLE_TEXT = 'font-family="sans-serif" font-size="2.6" fill="#333333"'
_INKSCAPE = "http://www.inkscape.org/namespaces/inkscape"


def _layer(name: str, body: list[str], transform: str = "") -> list[str]:
    """A group that Inkscape reads as a layer named ``name`` (LightBurn by its colour)."""
    where = f' transform="{transform}"' if transform else ""
    head = f'<g id="{name}" inkscape:groupmode="layer" inkscape:label="{name}"{where}>'
    return [head, *body, "</g>"]


def net_svg(net: Net) -> str:
    """The net as an SVG document whose user unit is one millimetre, with a legend of the line
    styles that occur and a 10 mm scale bar under the drawing."""
    points = np.array([p for f in net.faces for p in f.polygon])
    lo = points.min(axis=0) - SVG_MARGIN_MM
    hi = points.max(axis=0) + SVG_MARGIN_MM
    width, drawing_h = hi - lo
    # SVG's y axis points down: mirror about the box so the drawing keeps the sheet's y up
    flip = f"matrix(1 0 0 -1 {-lo[0]:.6g} {hi[1]:.6g})"
    creases = net.scanned_creases()
    valleys = [c for c in creases if c.target_angle > 0]
    mountains = [c for c in creases if c.target_angle < 0]
    faces = [
        f'<polygon points="{" ".join(f"{x:.4f},{y:.4f}" for x, y in f.polygon)}" {STYLE_FACE}>'
        f"<title>face {f.id}</title></polygon>"
        for f in net.faces
    ]
    cuts = [_line(c.segment, STYLE_CUT) for c in net.cuts]

    def folds(group: list) -> list[str]:
        return [
            _line(c.segment, STYLE_VALLEY if c.target_angle > 0 else STYLE_MOUNTAIN,
                  f"crease {c.id}: {math.degrees(c.target_angle):.2f}°")
            for c in group
        ]  # fmt: skip

    kinds = [("cut", STYLE_CUT, len(net.cuts))]
    kinds += (
        [("valley fold (lifts toward the laser)", STYLE_VALLEY, len(valleys))] if valleys else []
    )
    kinds += [("mountain fold", STYLE_MOUNTAIN, len(mountains))] if mountains else []
    height = drawing_h + _LEGEND_ROW_MM * (len(kinds) + 2.5)
    out = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<svg xmlns="http://www.w3.org/2000/svg" xmlns:inkscape="{_INKSCAPE}" '
        f'width="{width:.3f}mm" height="{height:.3f}mm" viewBox="0 0 {width:.3f} {height:.3f}">',
        f"<title>{escape(net.name)}: " + ", ".join(f"{k} {n}" for k, _, n in kinds) + "</title>",
        f'<g transform="{flip}" fill="none" stroke-linecap="round">',
        *_layer("FACES", faces),
        *_layer("CUT", cuts),
        *_layer("FOLD-valley", folds(valleys)),
        *(_layer("FOLD-mountain", folds(mountains)) if mountains else []),
        "</g>",
        *_layer("LEGEND", _legend(net.name, kinds, drawing_h)),
        "</svg>",
    ]
    return "\n".join(out) + "\n"


def _legend(name: str, kinds: list[tuple[str, str, int]], top: float) -> list[str]:
    """The model's name, one row per line style (sample, name, count), then a 10 mm scale bar:
    rows under the drawing, in SVG coordinates."""
    x, y = SVG_MARGIN_MM, top + _LEGEND_ROW_MM
    out = [f'<text x="{x:.3f}" y="{y:.3f}" {STYLE_TEXT} font-weight="bold">{escape(name)}</text>']
    for label, style, count in kinds:
        y += _LEGEND_ROW_MM
        out.append(f'<path d="M {x:.3f} {y - 0.9:.3f} h 8" fill="none" {style}/>')
        out.append(
            f'<text x="{x + 10:.3f}" y="{y:.3f}" {STYLE_TEXT}>{escape(label)} ({count})</text>'
        )
    y += _LEGEND_ROW_MM
    bar = f"M {x:.3f} {y - 1.6:.3f} v 1 h 10 v -1"
    out.append(f'<path d="{bar}" fill="none" stroke="#333333" stroke-width="0.25"/>')
    out.append(f'<text x="{x + 12:.3f}" y="{y:.3f}" {STYLE_TEXT}>10 mm</text>')
    return out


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
