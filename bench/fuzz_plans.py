"""Hostile plans: mutate real plans in every way that must be refused, run each through `run`.

Base plans are made here by the planner (open cube and tetrahedron, adaptive and uniform, and
the no-delay strategy's cube, which is consistent in itself but heats the sheet past T_u).
Each mutation is one that a careful, hostile user could write and that the controller must
refuse: a pass at another power or speed, an angle the calibration does not give, a duration
or prediction that is not the plan's own, numbers of the wrong type (``true``), out of range
(1e308, 1.18e21), non-finite (``NaN``, ``-Infinity``) or 5000 digits long anywhere (free-form
``parameters`` included), commands dropped, doubled or swapped, unknown keys, truncated text,
a shifted thermal grid, looser thresholds, a retuned material, and a plan file that is a FIFO
or a device. Every mutated plan goes through the real ``laserfold run`` command in this process
(typer's runner) with a pseudo terminal as the marker, so a byte sent would be seen.

``--json`` prints ``plans`` (mutations tried, ≥ 2000 by default), ``accepted_hostile`` (must be
0), ``tracebacks`` (0: every refusal is a one-line exit 2), ``bytes_sent_for_rejected`` (0),
``rejection_ms_p50`` / ``_p99`` / ``_max`` (wall time of a whole ``run`` invocation, machine
loaded by the other helpers' work), and the count per mutation kind.
"""

from __future__ import annotations

import json
import math
import os
import random
import statistics
import tempfile
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

from _common import bench_parser, report

Mutation = Callable[[dict[str, Any], random.Random], str | None]


def make_bases() -> dict[str, str]:
    """Plan texts the controller accepts, and the no-delay cube (refused for its heat)."""
    from laserfold.planner.profiles import load_machine, load_material
    from laserfold.planner.strategies import Planner
    from laserfold.planner.unfold import net_for

    machine, material = load_machine(None), load_material(None)
    bases: dict[str, str] = {}
    for model in ("open-cube", "tetrahedron"):
        planner = Planner(net_for(model, machine), material, machine, samples=6, seed=1)
        for strategy in ("adaptive", "uniform", "no-delay"):
            if model == "tetrahedron" and strategy == "no-delay":
                continue
            plan = planner.plan(strategy, "astar").plan
            bases[f"{model}/{strategy}"] = plan.model_dump_json()
    return bases


# --- mutations: each returns the hostile plan's text (None: does not apply to this plan) ------
def _dump(data: dict[str, Any]) -> str:
    return json.dumps(data, allow_nan=True)


def _passes(data: dict[str, Any], op: str | None = None) -> list[dict[str, Any]]:
    return [c for c in data["commands"] if c["op"] != "delay" and op in (None, c["op"])]


def _pick(rng: random.Random, items: list[Any]) -> Any:
    return items[rng.randrange(len(items))] if items else None


def power(data: dict[str, Any], rng: random.Random) -> str | None:
    cmd = _pick(rng, _passes(data))
    cmd["power_w"] = round(cmd["power_w"] * rng.choice([1.02, 1.5, 2.0, 10.0, 0.5]), 6)
    return _dump(data)


def fold_at_cut_power(data: dict[str, Any], rng: random.Random) -> str | None:
    cmd = _pick(rng, _passes(data, "fold"))
    cmd["power_w"] = data["material"]["cut_power_w"]
    return _dump(data)


def speed(data: dict[str, Any], rng: random.Random) -> str | None:
    cmd = _pick(rng, _passes(data))
    cmd["speed_mm_s"] = cmd["speed_mm_s"] * rng.choice([1.05, 2.0, 4.0])
    return _dump(data)


def angle(data: dict[str, Any], rng: random.Random) -> str | None:
    cmd = _pick(rng, _passes(data, "fold"))
    cmd["angle_delta"] = cmd["angle_delta"] * rng.choice([1.1, 2.0, 0.5, -1.0])
    return _dump(data)


def duration(data: dict[str, Any], rng: random.Random) -> str | None:
    cmd = _pick(rng, _passes(data))
    cmd["duration_s"] = cmd["duration_s"] * rng.choice([0.5, 1.5, 3.0])
    return _dump(data)


def prediction(data: dict[str, Any], rng: random.Random) -> str | None:
    cmd = _pick(rng, data["commands"])
    cmd["predicted_max_c"] = rng.choice(
        [cmd["predicted_max_c"] - rng.uniform(0.1, 30.0), cmd["predicted_max_c"] + 5.0, -1.0,
         1.18e21, 0.0]
    )  # fmt: skip
    return _dump(data)


def summary_peak(data: dict[str, Any], rng: random.Random) -> str | None:
    data["summary"]["peak_temp_c"] -= rng.uniform(1.0, 40.0)
    return _dump(data)


def _numbers(node: Any, path: tuple = ()) -> list[tuple]:
    """Paths of every number in ``node`` (lists sampled: first, middle and last items)."""
    out: list[tuple] = []
    if isinstance(node, dict):
        for k, v in node.items():
            out += _numbers(v, (*path, k))
    elif isinstance(node, list):
        picks = sorted({0, len(node) // 2, len(node) - 1}) if node else []
        for i in picks:
            out += _numbers(node[i], (*path, i))
    elif isinstance(node, int | float) and not isinstance(node, bool):
        out.append(path)
    return out


def _set(data: dict[str, Any], path: tuple, value: Any) -> None:
    node = data
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value


#: a value substituted into the text (json.dumps cannot write 5000 digits, Python refuses)
_LONG = "9" * 5000


def wrong_number(data: dict[str, Any], rng: random.Random) -> str | None:
    # not in ``parameters``: a free-form record of how the plan was made that nothing acts on
    # (its numbers are still held finite and bounded: non_finite, long_integer)
    path = _pick(rng, [p for p in _numbers(data) if p[0] != "parameters"])
    value = rng.choice([True, False, "12", None, [1.0], {"x": 1}])
    _set(data, path, value)
    return _dump(data)


def non_finite(data: dict[str, Any], rng: random.Random) -> str | None:
    path = _pick(rng, _numbers(data) + [("parameters", "path")])
    _set(data, path, rng.choice([math.nan, math.inf, -math.inf]))
    return _dump(data)


def absurd(data: dict[str, Any], rng: random.Random) -> str | None:
    choices = [p for p in _numbers(data) if p[0] in ("commands", "net", "summary", "thermal")]
    path = _pick(rng, choices)
    _set(data, path, rng.choice([1e308, -1e308, 1.18e21, 1e12, -1e9]))
    return _dump(data)


def long_integer(data: dict[str, Any], rng: random.Random) -> str | None:
    path = _pick(rng, _numbers(data) + [("parameters", "grid"), ("commands", 0, "index")])
    _set(data, path, "__LONG__")
    return _dump(data).replace('"__LONG__"', _LONG)


def drop_command(data: dict[str, Any], rng: random.Random) -> str | None:
    passes = _passes(data)
    data["commands"].remove(_pick(rng, passes))
    return _dump(data)


def double_command(data: dict[str, Any], rng: random.Random) -> str | None:
    i = rng.randrange(len(data["commands"]))
    if data["commands"][i]["op"] == "delay":
        return None
    data["commands"].insert(i, dict(data["commands"][i]))
    return _dump(data)


def swap_commands(data: dict[str, Any], rng: random.Random) -> str | None:
    cmds = data["commands"]
    i, j = rng.randrange(len(cmds)), rng.randrange(len(cmds))
    if cmds[i] == cmds[j] or {k: v for k, v in cmds[i].items() if k != "index"} == {
        k: v for k, v in cmds[j].items() if k != "index"
    }:
        return None
    cmds[i], cmds[j] = cmds[j], cmds[i]
    return _dump(data)


def unknown_key(data: dict[str, Any], rng: random.Random) -> str | None:
    target = rng.choice([data, _pick(rng, data["commands"]), data["machine"], data["material"]])
    target[rng.choice(["laser_override", "power", "speed", "Power_w"])] = 1
    return _dump(data)


def truncated(data: dict[str, Any], rng: random.Random) -> str | None:
    text = _dump(data)
    return text[: rng.randrange(1, len(text) - 1)]


def grid(data: dict[str, Any], rng: random.Random) -> str | None:
    spec = data["thermal"]
    kind = rng.choice(["shift", "coarse", "huge"])
    if kind == "shift":
        spec["origin_mm"] = [
            spec["origin_mm"][0] + rng.choice([200.0, -200.0]),
            spec["origin_mm"][1],
        ]
    elif kind == "coarse":
        spec["cell_mm"] *= 4
    else:
        spec["shape"] = [4000, 4000]
    return _dump(data)


def looser_thresholds(data: dict[str, Any], rng: random.Random) -> str | None:
    m = data["machine"]
    m["t_upper_c"], m["t_limit_c"] = 140.0, 149.0
    m["camera"]["saturation_c"] = 400.0
    return _dump(data)


def material(data: dict[str, Any], rng: random.Random) -> str | None:
    key = rng.choice(["absorptivity", "conductivity_w_mk", "thickness_mm", "fold_power_w"])
    data["material"][key] *= rng.choice([0.5, 2.0])
    data["material"][key] = (
        min(data["material"][key], 1.0) if key == "absorptivity" else data["material"][key]
    )
    return _dump(data)


MUTATIONS: dict[str, Mutation] = {
    f.__name__: f
    for f in (
        power, fold_at_cut_power, speed, angle, duration, prediction, summary_peak, wrong_number,
        non_finite, absurd, long_integer, drop_command, double_command, swap_commands,
        unknown_key, truncated, grid, looser_thresholds, material,
    )
}  # fmt: skip


def check_bases(bases: dict[str, str]) -> None:
    """The unmutated plans must pass (else refusing their mutations proves nothing), the
    no-delay cube must be refused for its heat alone."""
    from laserfold.controller.validate import validate_plan_text
    from laserfold.planner.errors import InputError
    from laserfold.planner.profiles import load_machine

    machine = load_machine(None)
    for name, text in bases.items():
        try:
            validate_plan_text(text, name, machine)
        except InputError as e:
            if name != "open-cube/no-delay" or "above T_u" not in str(e):
                raise SystemExit(f"base plan {name} is refused: {e}") from None
        else:
            if name == "open-cube/no-delay":
                raise SystemExit("the no-delay cube stays under T_u: pick a hotter base")


# --- running them through `laserfold run` -----------------------------------------------------
class Runner:
    """``laserfold run`` in this process against a pseudo terminal standing in for the marker."""

    def __init__(self, folder: Path) -> None:
        from typer.testing import CliRunner

        from laserfold.controller.cli import register_commands
        from laserfold.controller.cli_common import app

        register_commands()
        self.app, self.cli = app, CliRunner()
        self.master, slave = os.openpty()
        self.port = os.ttyname(slave)
        os.set_blocking(self.master, False)
        self.folder = folder

    def sent_bytes(self) -> int:
        n = 0
        while True:
            try:
                chunk = os.read(self.master, 65536)
            except BlockingIOError:
                return n
            if not chunk:
                return n
            n += len(chunk)

    def run(self, path: Path) -> tuple[int, bool, float, int, str]:
        """Exit code, traceback seen, seconds, bytes at the marker, the one-line reason."""
        self.sent_bytes()
        t0 = time.perf_counter()
        result = self.cli.invoke(
            self.app,
            ["run", str(path), "--marker", self.port, "--camera", "none",
             "--state-dir", str(self.folder / "state")],
        )  # fmt: skip
        seconds = time.perf_counter() - t0
        crashed = result.exception is not None and not isinstance(result.exception, SystemExit)
        output = result.output
        traceback = crashed or "Traceback" in output or len(output.strip().splitlines()) > 1
        return result.exit_code, traceback, seconds, self.sent_bytes(), output.strip()


def main() -> None:
    ap = bench_parser(__doc__)
    ap.add_argument("--plans", type=int, default=2000, help="mutated plans to try")
    ap.add_argument("--seed", type=int, default=12)
    args = ap.parse_args()
    rng = random.Random(args.seed)
    bases = make_bases()
    kinds = Counter[str]()
    accepted: list[str] = []
    tracebacks: list[str] = []
    times: list[float] = []
    by_kind: dict[str, list[float]] = {}
    sent_rejected = 0
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        runner = Runner(folder)
        check_bases(bases)
        cases: list[tuple[str, str | Path]] = []
        cases.append(("hot_plan", bases.pop("open-cube/no-delay")))
        fifo = folder / "plan.fifo"
        os.mkfifo(fifo)
        cases += [("fifo", fifo), ("device", Path("/dev/zero")), ("device", Path("/dev/urandom"))]
        names = list(bases)
        while len(cases) < args.plans:
            kind = rng.choice(list(MUTATIONS))
            text = MUTATIONS[kind](json.loads(bases[rng.choice(names)]), rng)
            if text is not None:
                cases.append((kind, text))
        for kind, case in cases:
            if isinstance(case, Path):
                path = case
            else:
                path = folder / "plan.json"
                path.write_text(case)
            code, tb, seconds, sent, out = runner.run(path)
            kinds[kind] += 1
            if tb:
                tracebacks.append(f"{kind}: {out[-300:]}")
            if code != 2:
                accepted.append(f"{kind}: exit {code}: {out[-200:]}")
            else:
                times.append(seconds)
                by_kind.setdefault(kind, []).append(seconds)
                sent_rejected += sent
    times.sort()
    result = {
        "plans": len(cases),
        "base_plans": sorted(names) + ["open-cube/no-delay"],
        "accepted_hostile": len(accepted),
        "tracebacks": len(tracebacks),
        "bytes_sent_for_rejected": sent_rejected,
        "rejection_ms_p50": round(1e3 * statistics.median(times), 1) if times else None,
        "rejection_ms_p99": (
            round(1e3 * times[min(len(times) - 1, int(0.99 * len(times)))], 1) if times else None
        ),
        "rejection_ms_max": round(1e3 * times[-1], 1) if times else None,
        "load_average_1min": round(os.getloadavg()[0], 1),
        "mutations": dict(sorted(kinds.items())),
        "rejection_ms_max_by_kind": {k: round(1e3 * max(v), 1) for k, v in sorted(by_kind.items())},
        "accepted_examples": accepted[:5],
        "traceback_examples": tracebacks[:3],
    }
    report(result, args.json)


if __name__ == "__main__":
    main()
