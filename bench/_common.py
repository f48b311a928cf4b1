"""What every benchmark script shares: its command line and how it prints its result.

Each ``bench/<name>.py`` is run as a script (``python bench/<name>.py --json``), so it finds this
module beside it on ``sys.path`` and imports it as ``_common``; the leading underscore keeps it
out of ``make bench``, which runs every other script in this folder.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from collections.abc import Callable, Mapping
from pathlib import Path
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


def run_demo_plan(url_for_log: Callable[[Path], str], samples: int = 20) -> dict[str, Any]:
    """Plan the antenna as ``laserfold demo`` does and run it by the executor on the marker
    at ``url_for_log(log path)``, camera off. Returns the plan, the device's execution log
    records, the job's final state and the run's wall seconds (keys ``plan``, ``records``,
    ``state``, ``wall_s``): the machine-time benchmarks of both backends read those."""
    from laserfold.controller.executor import Control, RunOptions, execute_job
    from laserfold.controller.journal import Journal
    from laserfold.planner.planfile import save_plan
    from laserfold.planner.profiles import Machine, Material
    from laserfold.planner.strategies import Planner
    from laserfold.planner.unfold import net_for
    from laserfold.sim_hw.execution_log import read_log

    with tempfile.TemporaryDirectory() as tmp:
        log = Path(tmp) / "exec.jsonl"
        base = Machine()
        machine = base.model_copy(
            update={
                "marker": base.marker.model_copy(update={"url": url_for_log(log)}),
                "camera": base.camera.model_copy(update={"url": "none"}),
            }
        )
        net = net_for("antenna", machine)
        plan = Planner(net, Material(), machine, samples=samples).plan("adaptive", "astar").plan
        path = Path(tmp) / "plan.json"
        save_plan(plan, path)
        journal = Journal(Path(tmp) / "journal.sqlite3")
        job = journal.create_job(
            "plan.json", path.read_text(), len(plan.commands), dry_run=False, submitted_by=None
        )
        t0 = time.monotonic()
        final = execute_job(journal, job.id, machine, Control(), RunOptions(pause_ends_run=True))
        wall = time.monotonic() - t0
        return {"plan": plan, "records": read_log(log), "state": final.state.value, "wall_s": wall}
