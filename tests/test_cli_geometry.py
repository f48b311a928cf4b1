"""``laserfold models`` and ``laserfold net``: outputs read back (JSON, SVG, DXF), and every
kind of bad input answered with exit 2 and one line on stderr, never a traceback."""

import json
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import ezdxf
import pytest
import trimesh
from typer.testing import CliRunner

import laserfold.controller.cli_geometry  # noqa: F401  (registers models and net)
from laserfold.controller.cli_common import app
from laserfold.planner.netfile import load_net

RUN = CliRunner()

OBJ = {
    "nonmanifold.obj": "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nv 0 -1 0\nf 1 2 3\nf 2 1 4\nf 1 2 5\n",
    "disconnected.obj": "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 5 5 5\nv 6 5 5\nv 5 6 5\nf 1 2 3\nf 4 5 6\n",
    "degenerate.obj": "v 0 0 0\nv 1 0 0\nv 2 0 0\nv 0 1 0\nf 1 2 3\nf 1 4 2\n",
    "nan.obj": "v nan 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n",
    "winding.obj": "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nf 1 2 3\nf 2 3 4\n",
    "duplicate.obj": "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nf 1 2 3\nf 3 2 4\nf 2 3 1\n",
}
BAD = {
    "missing.stl": (None, "no such mesh file or built-in model"),
    "empty.stl": ("", "empty file"),
    "garbage.stl": ("hello world\n", "the mesh has no faces"),
    "noface.stl": ("solid x\nendsolid x\n", "the mesh has no faces"),
    "mesh.txt": ("v 0 0 0\n", "unsupported mesh format '.txt'"),
    "nonmanifold.obj": (OBJ["nonmanifold.obj"], "non-manifold: 1 edge(s) shared by more than two"),
    "disconnected.obj": (OBJ["disconnected.obj"], "in 2 separate pieces"),
    "degenerate.obj": (OBJ["degenerate.obj"], "1 degenerate face(s) with zero area"),
    "nan.obj": (OBJ["nan.obj"], "vertex 0 has a NaN or infinite coordinate"),
    "winding.obj": (OBJ["winding.obj"], "not consistently oriented"),
    "duplicate.obj": (OBJ["duplicate.obj"], "1 duplicate face(s) (first: face 2)"),
}


def _one_line_error(result, expected: str) -> None:
    assert result.exit_code == 2, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("laserfold: ") and expected in lines[0]
    assert "Traceback" not in result.output


@pytest.mark.parametrize("name", sorted(BAD))
def test_bad_mesh_files_exit_2_with_one_line(tmp_path, name):
    content, expected = BAD[name]
    path = tmp_path / name
    if content is not None:
        path.write_text(content)
    result = RUN.invoke(app, ["net", str(path), "-o", str(tmp_path / "net.json")])
    _one_line_error(result, expected)
    assert not (tmp_path / "net.json").exists()


def test_directory_unknown_model_too_large_and_unwritable_output(tmp_path):
    out = str(tmp_path / "net.json")
    _one_line_error(RUN.invoke(app, ["net", str(tmp_path), "-o", out]), "is a directory")
    _one_line_error(RUN.invoke(app, ["net", "sphere", "-o", out]), "built-ins: open-cube")
    huge = tmp_path / "huge.stl"
    trimesh.creation.box(extents=(200, 200, 200)).export(huge)
    _one_line_error(RUN.invoke(app, ["net", str(huge), "-o", out]), "its net cannot fit")
    # a 106 x 30 mm plate: small surface, but its net is longer than the room in the work area
    plate = tmp_path / "plate.stl"
    trimesh.creation.box(extents=(106, 30, 1)).export(plate)
    _one_line_error(RUN.invoke(app, ["net", str(plate), "-o", out]), "larger than the work area")
    _one_line_error(
        RUN.invoke(app, ["net", "open-cube", "-o", str(tmp_path / "no" / "net.json")]),
        "cannot write the net",
    )
    bad_machine = tmp_path / "machine.toml"
    bad_machine.write_text("work_area_size_mm = [110.0, -5.0]\n")
    _one_line_error(
        RUN.invoke(app, ["net", "open-cube", "-o", out, "--machine", str(bad_machine)]),
        "work_area_size_mm",
    )


def test_models_json_lists_every_model():
    result = RUN.invoke(app, ["models", "--json"])
    assert result.exit_code == 0
    models = json.loads(result.stdout)["models"]
    names = {m["name"] for m in models}
    assert {"open-cube", "closed-cube", "tetrahedron", "pyramid", "cross", "antenna"} <= names
    assert all(set(m) == {"name", "faces", "description"} for m in models)
    human = RUN.invoke(app, ["models"])
    assert human.exit_code == 0 and "antenna" in human.stdout


def test_net_writes_json_svg_and_dxf_that_read_back(tmp_path):
    out, svg, dxf = tmp_path / "net.json", tmp_path / "net.svg", tmp_path / "net.dxf"
    result = RUN.invoke(
        app, ["net", "cross", "-o", str(out), "--svg", str(svg), "--dxf", str(dxf), "--json"]
    )
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    for key in (
        "faces", "creases", "cut_length_mm", "tree_depth", "narrowest_face_mm", "bbox_mm",
        "seconds",
    ):  # fmt: skip
        assert key in summary
    net = load_net(out)
    assert summary["faces"] == len(net.faces) == 14 and summary["creases"] == 13
    # SVG: true scale in mm, one line per cut and per scanned crease, valley style for + folds
    root = ET.parse(svg).getroot()
    assert root.get("width").endswith("mm") and root.get("height").endswith("mm")
    x0, y0, x1, y1 = summary["bbox_mm"]
    assert float(root.get("width")[:-2]) == pytest.approx(x1 - x0 + 10.0, abs=1e-3)
    lines = root.findall(".//{http://www.w3.org/2000/svg}line")
    assert len(lines) == len(net.cuts) + 13
    assert sum(1 for ln in lines if "stroke-dasharray" in ln.attrib) == 13
    # DXF: layers CUT and FOLD with the same segments
    doc = ezdxf.readfile(dxf)
    entities = list(doc.modelspace())
    assert {e.dxf.layer for e in entities} == {"CUT", "FOLD"}
    assert sum(e.dxf.layer == "CUT" for e in entities) == len(net.cuts)
    assert sum(e.dxf.layer == "FOLD" for e in entities) == 13


def test_the_installed_command_fails_cleanly_in_a_real_process(tmp_path):
    code = "from laserfold.controller.cli import main; main()"
    path = tmp_path / "nan.obj"
    path.write_text(OBJ["nan.obj"])
    proc = subprocess.run(
        [sys.executable, "-c", code, "net", str(path), "-o", str(tmp_path / "n.json")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr.strip().count("\n") == 0 and "NaN" in proc.stderr
    assert not Path(tmp_path / "n.json").exists()
