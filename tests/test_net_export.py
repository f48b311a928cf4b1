"""Net drawings as laser software reads them: SVG layers, legend and scale; DXF lines on
layers CUT and FOLD, read with a parser of DXF's group codes written here (not ezdxf, which
wrote the file)."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from laserfold.planner.net_export import net_svg, write_dxf
from laserfold.planner.netfile import Crease
from laserfold.planner.profiles import Machine
from laserfold.planner.unfold import net_for

SVG = "{http://www.w3.org/2000/svg}"
INKSCAPE = "{http://www.inkscape.org/namespaces/inkscape}"


def _layers(root: ET.Element) -> dict[str, ET.Element]:
    return {g.get(f"{INKSCAPE}label"): g for g in root.iter(f"{SVG}g") if g.get(f"{INKSCAPE}label")}


def test_svg_strokes_every_face_and_names_its_layers_and_legend():
    net = net_for("cross", Machine())
    root = ET.fromstring(net_svg(net))
    layers = _layers(root)
    assert {"FACES", "CUT", "FOLD-valley", "LEGEND"} <= set(layers)
    faces = layers["FACES"].findall(f"{SVG}polygon")
    assert len(faces) == len(net.faces)
    assert all(f.get("stroke") not in (None, "none") for f in faces)  # lines, not only fills
    assert len(layers["CUT"].findall(f"{SVG}line")) == len(net.cuts)
    legend = " ".join(t.text or "" for t in layers["LEGEND"].iter(f"{SVG}text"))
    assert f"cut ({len(net.cuts)})" in legend and "valley fold" in legend and "10 mm" in legend
    assert "mountain" not in legend  # the cross unfolds with valley folds only
    bar = [p.get("d") for p in layers["LEGEND"].findall(f"{SVG}path") if "h 10" in p.get("d")]
    assert len(bar) == 1  # the scale bar: 10 user units = 10 mm (width is in mm)
    width_mm = float(root.get("width")[:-2])
    assert width_mm == pytest.approx(float(root.get("viewBox").split()[2]))


def test_mountain_folds_get_their_own_style_and_legend_entry():
    net = net_for("tetrahedron", Machine())
    first = net.creases[0]
    flipped = Crease(**{**first.model_dump(), "target_angle": -abs(first.target_angle)})
    net = net.model_copy(update={"creases": [flipped, *net.creases[1:]]})
    layers = _layers(ET.fromstring(net_svg(net)))
    assert len(layers["FOLD-mountain"].findall(f"{SVG}line")) == 1
    legend = " ".join(t.text or "" for t in layers["LEGEND"].iter(f"{SVG}text"))
    assert "mountain fold (1)" in legend


def _dxf_entities(path: Path) -> tuple[dict[str, str], list[dict[str, str]]]:
    """Header variables and the ENTITIES section's entities, from DXF's (code, value) pairs."""
    lines = path.read_text().splitlines()
    pairs = [(lines[i].strip(), lines[i + 1].strip()) for i in range(0, len(lines) - 1, 2)]
    header, entities, section, current = {}, [], None, None
    for i, (code, value) in enumerate(pairs):
        if (code, value) == ("0", "ENDSEC"):
            section, current = None, None
        elif code == "2" and i and pairs[i - 1] == ("0", "SECTION"):
            section = value
        elif code == "9" and section == "HEADER":
            header[value] = pairs[i + 1][1]
        elif section == "ENTITIES" and code == "0":
            current = {"type": value}
            entities.append(current)
        elif section == "ENTITIES" and current is not None:
            current.setdefault(code, value)
    return header, entities


def test_dxf_holds_lines_in_mm_on_layers_cut_and_fold(tmp_path):
    net = net_for("cross", Machine())
    path = tmp_path / "cross.dxf"
    write_dxf(net, path)
    header, entities = _dxf_entities(path)
    assert header["$INSUNITS"] == "4"  # millimetres
    assert {e["type"] for e in entities} == {"LINE"}
    layers = [e["8"] for e in entities]
    assert layers.count("CUT") == len(net.cuts)
    assert layers.count("FOLD") == len(net.scanned_creases())
    (x0, y0), (x1, y1) = net.cuts[0].segment
    first = next(e for e in entities if e["8"] == "CUT")
    got = [float(first[k]) for k in ("10", "20", "11", "21")]
    assert got == pytest.approx([x0, y0, x1, y1])
