"""What every benchmark script shares: its command line and how it prints its result.

Each ``bench/<name>.py`` is run as a script (``python bench/<name>.py --json``), so it finds this
module beside it on ``sys.path`` and imports it as ``_common``; the leading underscore keeps it
out of ``make bench``, which runs every other script in this folder.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Mapping
from typing import Any


def bench_parser(doc: str | None) -> argparse.ArgumentParser:
    """A parser described by the first line of the script's docstring, with ``--json``."""
    ap = argparse.ArgumentParser(description=(doc or "").split("\n")[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    return ap


def report(result: Mapping[str, Any], as_json: bool, line: str = "{}: {}") -> None:
    """``result`` as one JSON object on stdout, or one ``line`` (key, value) per entry."""
    if as_json:
        print(json.dumps(result))
    else:
        for key, value in result.items():
            print(line.format(key, value))
