"""The screenshot tool (docs/screenshots.py) drives a real headless Chromium: a net drawing it
renders comes back as a PNG of the page with the drawing in it. Skipped without chromium."""

from __future__ import annotations

import importlib.util
import struct
import zlib
from pathlib import Path

import pytest

from laserfold.planner.net_export import write_svg
from laserfold.planner.profiles import Machine
from laserfold.planner.unfold import net_for

TOOL = Path(__file__).resolve().parent.parent / "docs" / "screenshots.py"


def _tool():
    spec = importlib.util.spec_from_file_location("screenshots", TOOL)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _png_rows(path: Path) -> tuple[int, int, list[bytes]]:
    """Width, height and the filtered scanlines of an 8-bit RGB(A) PNG (enough to see ink)."""
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    pos, idat, width = 8, b"", 0
    while pos < len(data):
        (length,), kind = struct.unpack(">I", data[pos : pos + 4]), data[pos + 4 : pos + 8]
        body = data[pos + 8 : pos + 8 + length]
        if kind == b"IHDR":
            width, height = struct.unpack(">II", body[:8])
            channels = {2: 3, 6: 4}[body[9]]
        elif kind == b"IDAT":
            idat += body
        pos += 12 + length
    raw = zlib.decompress(idat)
    stride = 1 + width * channels
    return width, height, [raw[i * stride : (i + 1) * stride] for i in range(height)]


def test_chromium_renders_a_net_drawing(tmp_path):
    tool = _tool()
    if tool.chromium_path() is None:
        pytest.skip("chromium is not installed")
    svg = tmp_path / "net.svg"
    write_svg(net_for("tetrahedron", Machine()), svg)
    with tool.Chromium(400, 300) as browser:
        browser.goto(svg.as_uri(), settle_s=1.0)
        shot = browser.screenshot(tmp_path / "net.png")
    width, height, rows = _png_rows(shot)
    assert (width, height) == (400, 300)
    # the page is not blank: some scanlines carry more than one value (the net's lines)
    assert sum(len(set(row[1:])) > 2 for row in rows) > 50
