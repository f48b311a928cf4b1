"""Start-up time of the ``laserfold`` command: ``--help`` and ``models`` in fresh processes.

The goal (issue #14) is ≤ 0.5 s for both: the command modules import only typer at their
top and everything heavy inside the command that needs it (``controller/cli_common.py``).
Each figure is the minimum over ``--repeat`` fresh processes (the interpreter, the imports and
the output included), because a loaded machine only ever adds time. ``python_s`` is a bare
interpreter started the same way, for scale: what the machine costs before laserfold does
anything.

Usage: ``python bench/cli_startup.py [--json] [--repeat N]``. ``cli_startup_s`` is the larger
of the two commands' minima (``bench/planning.py`` reports it under the same key).
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

from _common import bench_parser, report

LASERFOLD = Path(sys.executable).with_name("laserfold")


def best_of(argv: list[str], repeat: int) -> float:
    """The fastest of ``repeat`` runs of ``argv`` to completion (s), output discarded."""
    best = float("inf")
    for _ in range(repeat):
        started = time.perf_counter()
        subprocess.run(argv, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        best = min(best, time.perf_counter() - started)
    return best


def cli_startup(repeat: int = 7) -> dict[str, float]:
    """The start-up figures: ``help_s``, ``models_s``, ``cli_startup_s`` and ``python_s``."""
    figures = {
        "help_s": best_of([str(LASERFOLD), "--help"], repeat),
        "models_s": best_of([str(LASERFOLD), "models"], repeat),
        "python_s": best_of([sys.executable, "-c", "pass"], repeat),
    }
    figures["cli_startup_s"] = max(figures["help_s"], figures["models_s"])
    return {k: round(v, 3) for k, v in figures.items()}


def main() -> None:
    ap = bench_parser(__doc__)
    ap.add_argument("--repeat", type=int, default=7, help="fresh processes per figure")
    args = ap.parse_args()
    report({**cli_startup(args.repeat), "repeat": args.repeat}, args.json)


if __name__ == "__main__":
    main()
