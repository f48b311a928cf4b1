"""Thermal benchmark: kernel throughput, a whole job, and the cost of waits.

Measured on the same machine in the same run, so the ratios mean something even on a busy
machine. Times are CPU seconds of this process (``time.process_time``), which is what "on
one core" means and what other processes on a shared machine disturb least; the wall-clock
job times are reported beside them (``*_wall``).

- ``mcells_per_s``: cell-updates per second of the explicit step, numba kernel against the
  numpy reference, at 50², 200², 1000², float32 and float64 (best of ``--repeat``);
- ``speedup_vs_numpy_200``: float32 kernel over float32 numpy reference at 200²;
- ``job_seconds_50`` / ``job_seconds_200``: replaying a whole uniform-delay job (2 s after
  every pass, the paper's baseline) of the 191-triangle antenna, net from the unfolder, on
  the net's grid with 50 and 200 cells along the sheet;
- ``passes_job_seconds_{25,50,200}``: the antenna's passes without delays (the fixed-order
  job, travel moves included) the way the planner runs them, one ``travel_scan`` per pass,
  with ``passes_job_fabrication_s`` its length and ``passes_job_peak_c_*`` its peak; at 200²
  also in float32 (``passes_job_seconds_200_float32``) with the largest difference from
  float64 in the peak and in the final field (``passes_job_float32_*_error_c_200``, °C);
- per-call costs at 25² and 50² (µs, mean over the antenna's distinct creases so that no
  call is a repeat the model remembers): ``scan_us_*`` a fold pass from a warm sheet,
  ``cool_travel_us_*`` the travel move before it, ``travel_scan_us_*`` the two in one call;
  ``min_wait_us_50``, ``min_wait_kernel_calls_50`` and ``min_wait_steps_50`` (explicit steps
  of 50² cells) for the wait before every 20th pass of
  the job with T_u 3 °C below that pass's peak (waits of 0.03 to 39 s, median 0.18 s; the
  antenna's adaptive plans wait 0.29 s on average);
- ``wait60_ms_50``: one 60 s wait from a hot state at 50² as ``cool`` does it (explicit
  steps below ``FAST_COOL_FROM_S``), and ``wait600_ms_50`` / ``wait3600_ms_50`` on the fast
  path (the link pattern already factorised: once per cut pattern), with
  ``fast_path_factor_ms_50`` the one-off factorisation; ``wait600_ms_200`` the same at 200².

    .venv/bin/python bench/thermal.py [--json] [--repeat 3]
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from _common import bench_parser, report

from laserfold.planner import thermal_kernels as k
from laserfold.planner.mesh_io import load_mesh
from laserfold.planner.planfile import CutCommand, FoldCommand
from laserfold.planner.process import ProcessModel, fixed_order_commands
from laserfold.planner.profiles import Machine, Material
from laserfold.planner.thermal import ThermalGrid, ThermalModel, simulate_commands
from laserfold.planner.unfold import unfold

#: explicit steps timed per size (numba, numpy): enough work to time, little enough to wait
STEPS = {50: (4000, 200), 200: (400, 20), 1000: (20, 2)}
#: the kernels' "no step maxima wanted"
NONE = np.empty(0)


def best_of(
    repeat: int, fn: Callable[[], Any], clock: Callable[[], float] = time.process_time
) -> float:
    """The fastest of ``repeat`` runs (s): the least disturbed timing on a shared machine."""
    best = math.inf
    for _ in range(repeat):
        started = clock()
        fn()
        best = min(best, clock() - started)
    return best


def kernel_rates(repeat: int) -> dict[str, dict[str, float]]:
    """Mcell-updates/s of the numba step and the numpy reference (no deposit: the stencil)."""
    rates: dict[str, dict[str, float]] = {}
    empty = (np.zeros(1, dtype=np.int64), np.zeros(0, dtype=np.int64), np.zeros(0))
    for n, (steps_numba, steps_numpy) in STEPS.items():
        for dtype in (np.float32, np.float64):
            rng = np.random.default_rng(0)
            field = np.zeros((n + 2, n + 2), dtype=dtype)
            field[1:-1, 1:-1] = 25 + 50 * rng.random((n, n))
            wx = np.zeros((n, n + 1), dtype=dtype)
            wy = np.zeros((n + 1, n), dtype=dtype)
            wx[:, 1:-1] = 1
            wy[1:-1, :] = 1
            d = dtype
            ta, coef = d(25.0), (d(0.2), d(0.999), d(0.0))
            no_cool = (0, d(0.0), d(0.0), d(0.0)) * 2  # no wait before the steps
            out, scratch = np.empty_like(field), np.zeros_like(field)
            k.run_pass(field, out, scratch, NONE, wx, wy, ta, *no_cool, 1, *coef, *empty, 0.0)

            def numba_steps(
                field=field, wx=wx, wy=wy, ta=ta, coef=coef, steps=steps_numba, no_cool=no_cool
            ) -> None:  # noqa: ANN001
                out, scratch = np.empty_like(field), np.zeros_like(field)
                k.run_pass(
                    field, out, scratch, NONE, wx, wy, ta, *no_cool, steps, *coef, *empty, 0.0
                )

            def numpy_steps(field=field, wx=wx, wy=wy, ta=ta, coef=coef, steps=steps_numpy) -> None:  # noqa: ANN001
                cur = field
                for _ in range(steps):
                    cur = k.diffuse_step_ref(cur, wx, wy, ta, *coef)[0]

            t_numba = best_of(repeat, numba_steps)

            t_numpy = best_of(repeat, numpy_steps)
            rates[f"{n}_{np.dtype(dtype).name}"] = {
                "numba": n * n * steps_numba / t_numba / 1e6,
                "numpy": n * n * steps_numpy / t_numpy / 1e6,
            }
    return rates


def antenna_job(cells: int, delay_s: float = 2.0) -> tuple[ThermalModel, list]:
    """The 191-triangle antenna's fixed-order job with ``delay_s`` after every pass (the
    uniform baseline's 2 s by default), on its grid."""
    machine, material = Machine(), Material()
    name, mesh = load_mesh("antenna")
    net = unfold(mesh, name, machine)
    commands = fixed_order_commands(net, ProcessModel(material, machine), delay_s=delay_s)
    grid = ThermalGrid.for_net(net, cells)
    return ThermalModel(grid, material, cuts={c.id: c.segment for c in net.cuts}), commands


def planner_passes(
    model: ThermalModel, commands: list, visit: Callable[[int, Any, float], None] | None = None
) -> tuple[Any, float]:
    """The passes as the planner runs them: the travel (the gap before each pass) and the
    pass in one ``travel_scan``, a cut complete after its last pass. ``visit(i, state,
    travel)`` sees the state before pass ``i``. Returns the final state and the peak."""
    state, peak, end, done = model.initial_state(), model.ambient_c, 0.0, {}
    for i, cmd in enumerate(commands):
        travel = max(cmd.start_s - end, 0.0)
        if visit is not None:
            visit(i, state, travel)
        state, pass_peak = model.travel_scan(
            state, travel, cmd.segment, cmd.power_w, cmd.speed_mm_s
        )
        peak, end = max(peak, pass_peak), cmd.start_s + cmd.duration_s
        if isinstance(cmd, CutCommand):
            done[cmd.cut] = done.get(cmd.cut, 0) + 1
            if done[cmd.cut] == model.material.cut_passes:
                state = model.complete_cut(state, cmd.cut)
    return state, peak


def per_call_us(cells: int, repeat: int) -> dict[str, float]:
    """Mean µs per ``scan``, travel ``cool`` and ``travel_scan`` at ``cells``, over the
    antenna's distinct creases from the sheet after its cuts (warm)."""
    model, commands = antenna_job(cells, delay_s=0.0)
    cuts = [c for c in commands if isinstance(c, CutCommand)]
    warm, _ = planner_passes(model, cuts)
    firsts = {c.crease: c for c in commands if isinstance(c, FoldCommand)}
    folds = list(firsts.values())
    travels = [0.02 + 0.001 * (i % 37) for i in range(len(folds))]
    calls = {
        "scan": lambda c, t: model.scan(warm, c.segment, c.power_w, c.speed_mm_s),
        "cool_travel": lambda c, t: model.cool(warm, t),
        "travel_scan": lambda c, t: model.travel_scan(warm, t, c.segment, c.power_w, c.speed_mm_s),
    }
    out = {}
    for name, call in calls.items():

        def run(call: Callable[[Any, float], Any] = call) -> None:
            for _ in range(20):
                for c, t in zip(folds, travels, strict=True):
                    call(c, t)

        run()  # compile, fill the caches of passes and waits
        out[f"{name}_us_{cells}"] = best_of(repeat, run) / (20 * len(folds)) * 1e6
    return out


def min_wait_cost(repeat: int) -> dict[str, float]:
    """µs, kernel calls and explicit steps per ``min_wait`` at 50² before every 20th pass of
    the job."""
    model, commands = antenna_job(50, delay_s=0.0)
    cases = []

    def keep(i: int, state: Any, travel: float) -> None:
        if i % 20 == 19:
            c = commands[i]
            ready = model.cool(state, travel)
            t_u = model.scan(ready, c.segment, c.power_w, c.speed_mm_s)[1] - 3.0
            cases.append((ready, c.segment, c.power_w, c.speed_mm_s, t_u))

    planner_passes(model, commands, keep)
    try_steps = sum(model._pass(*case[:3]).n for _, *case in cases)
    count = [0, 0]  # kernel calls, explicit steps, in one run
    run_pass = k.run_pass

    def counting(*args: Any) -> Any:
        count[0] += 1
        count[1] += args[7] + args[11] + args[15]  # whole wait steps, remainder, pass steps
        return run_pass(*args)

    def run() -> float:
        """Seconds in min_wait (each from a fresh state after its try-scan, as planned)."""
        spent = 0.0
        for state, *case in cases:
            fresh = model.with_field(state, state.field)
            model.scan(fresh, *case[:3])
            started = time.process_time()
            model.min_wait(fresh, *case)
            spent += time.process_time() - started
        return spent

    best = min(run() for _ in range(repeat + 1))
    k.run_pass = counting
    try:
        run()
    finally:
        k.run_pass = run_pass
    return {
        "min_wait_us_50": best / len(cases) * 1e6,
        "min_wait_kernel_calls_50": (count[0] - len(cases)) / len(cases),  # not the try-scans
        "min_wait_steps_50": (count[1] - try_steps) / len(cases),
        "min_wait_cases_50": len(cases),
    }


def hot_state(model: ThermalModel):  # noqa: ANN201
    """A sheet just after ten cut passes on one line (sharp peaks: the hard case)."""
    state = model.initial_state()
    seg = ((45.0, 50.0), (55.0, 50.0))
    for _ in range(10):
        state, _ = model.scan(state, seg, 20.0, 200.0)
    return state


def wait_ms(model: ThermalModel, seconds: float, repeat: int) -> float:
    """One wait from a fresh hot state (no basis kept from an earlier wait), best of."""
    base = hot_state(model)

    def once() -> None:
        model.cool(model.with_field(base, base.field), seconds)

    once()
    return best_of(repeat, once) * 1e3


def main() -> None:
    parser = bench_parser(__doc__)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    out: dict[str, Any] = {}
    rates = kernel_rates(args.repeat)
    out["mcells_per_s"] = rates
    out["speedup_vs_numpy_200"] = rates["200_float32"]["numba"] / rates["200_float32"]["numpy"]
    out["speedup_vs_numpy_200_float64"] = (
        rates["200_float64"]["numba"] / rates["200_float64"]["numpy"]
    )
    for cells in (25, 50):
        out.update(per_call_us(cells, args.repeat))
    out.update(min_wait_cost(args.repeat))
    for cells in (25, 50, 200):
        model, commands = antenna_job(cells, delay_s=0.0)
        planner_passes(model, commands[:20])  # compile
        repeat = args.repeat if cells < 200 else 1
        out[f"passes_job_seconds_{cells}"] = best_of(
            repeat, lambda m=model, c=commands: planner_passes(m, c)
        )
        final, peak = planner_passes(model, commands)
        out[f"passes_job_peak_c_{cells}"] = peak
        if cells == 50:
            out["passes_job_fabrication_s"] = commands[-1].start_s + commands[-1].duration_s
        if cells == 200:
            single = ThermalModel(model.grid, model.material, cuts=model.cuts, dtype=np.float32)
            planner_passes(single, commands[:20])  # compile
            out["passes_job_seconds_200_float32"] = best_of(
                1, lambda m=single, c=commands: planner_passes(m, c)
            )
            final32, peak32 = planner_passes(single, commands)
            out["passes_job_float32_peak_error_c_200"] = abs(peak32 - peak)
            out["passes_job_float32_field_error_c_200"] = float(
                np.abs(final32.field.astype(np.float64) - final.field).max()
            )
    for cells in (50, 200):
        model, commands = antenna_job(cells)
        simulate_commands(model, commands[:50])  # compile
        repeat = args.repeat if cells == 50 else 1
        started = time.perf_counter()
        out[f"job_seconds_{cells}"] = best_of(
            repeat, lambda m=model, c=commands: simulate_commands(m, c)
        )
        out[f"job_seconds_{cells}_wall"] = (time.perf_counter() - started) / repeat
        if cells == 50:
            history = simulate_commands(model, commands)
            out["job_commands"] = len(commands)
            out["job_fabrication_s"] = history.duration_s
            out["job_peak_c_50"] = history.peak_c
    square = ThermalModel(ThermalGrid.for_rect((0, 0), (100, 100), 2.0), Material())
    out["wait60_ms_50"] = wait_ms(square, 60.0, args.repeat)
    hot = hot_state(square)
    started = time.process_time()
    square.cool(hot, 600.0)
    out["fast_path_factor_ms_50"] = (time.process_time() - started) * 1e3
    out["wait600_ms_50"] = wait_ms(square, 600.0, args.repeat)
    out["wait3600_ms_50"] = wait_ms(square, 3600.0, args.repeat)
    fine = ThermalModel(ThermalGrid.for_rect((0, 0), (100, 100), 0.5), Material())
    out["wait600_ms_200"] = wait_ms(fine, 600.0, 1)
    report(out, args.json)


if __name__ == "__main__":
    main()
