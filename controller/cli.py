"""Entry point of the ``laserfold`` command: imports every ``cli_*`` module, then runs the app.

Each ``cli_*`` module registers its commands on :data:`cli_common.app` when imported, so a new
command module needs no edit here.
"""

from __future__ import annotations

import importlib
import pkgutil
from pathlib import Path

from . import cli_common


def register_commands() -> None:
    package = __name__.rsplit(".", 1)[0]
    for info in pkgutil.iter_modules([str(Path(__file__).parent)]):
        if info.name.startswith("cli_") and info.name != "cli_common":
            importlib.import_module(f"{package}.{info.name}")


def main() -> None:
    register_commands()
    cli_common.app(prog_name="laserfold")
