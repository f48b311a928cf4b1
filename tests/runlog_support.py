"""Small plans and synthetic recordings for the run-log, review and calibration tests.

The plan is built by hand (two 20 mm squares joined by one crease, with
:class:`plan_builder.PlanBuilder`) so these tests do not depend on the planner; the synthetic
run writes through the real :class:`RunLog`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from plan_builder import PlanBuilder

from laserfold.controller.runlog import RunLog
from laserfold.planner.netfile import Crease, Cut, Face, Net, SourceMesh
from laserfold.planner.planfile import Plan, ThermalGridSpec
from laserfold.planner.profiles import Machine, Material
from laserfold.sim_hw.world import Perturbation

ROOT = [(10.0, 10.0), (30.0, 10.0), (30.0, 30.0), (10.0, 30.0)]
CHILD = [(30.0, 10.0), (50.0, 10.0), (50.0, 30.0), (30.0, 30.0)]
CREASE = ((30.0, 10.0), (30.0, 30.0))
CUTS = [
    ((10.0, 10.0), (30.0, 10.0)),
    ((10.0, 30.0), (10.0, 10.0)),
    ((30.0, 30.0), (10.0, 30.0)),
    ((30.0, 10.0), (50.0, 10.0)),
    ((50.0, 10.0), (50.0, 30.0)),
    ((50.0, 30.0), (30.0, 30.0)),
]


def two_face_plan(
    fold_passes: int = 4, delay_s: float = 1.0, final_delay_s: float = 0.0, target: float = 1.5
) -> Plan:
    """Six cuts, then ``fold_passes`` fold passes on the one crease (to ``target`` rad), each
    followed by a delay (the last one ``final_delay_s`` when that is given)."""
    net = Net(
        name="two-squares",
        faces=[Face(id=0, polygon=ROOT, parent=None), Face(id=1, polygon=CHILD, parent=0)],
        creases=[Crease(id=0, parent=0, child=1, segment=CREASE, target_angle=target)],
        cuts=[Cut(id=i, segment=s, faces=[0 if i < 3 else 1]) for i, s in enumerate(CUTS)],
        mesh=SourceMesh(
            vertices=[(10, 10, 0), (30, 10, 0), (30, 30, 0), (10, 30, 0), (50, 10, 0), (50, 30, 0)],
            faces=[(0, 1, 2), (0, 2, 3), (1, 4, 5), (1, 5, 2)],
            net_face=[0, 0, 1, 1],
        ),
    )
    b = PlanBuilder(net, Material(), Machine())
    for i, seg in enumerate(CUTS):
        b.cut(i, seg, predicted_max_c=60.0 + i)
    for p in range(fold_passes):
        b.fold(0, CREASE, angle_delta=target / fold_passes, predicted_max_c=70.0 + p)
        b.delay(final_delay_s if final_delay_s and p == fold_passes - 1 else delay_s, 40.0)
    return b.plan(
        created="2026-12-12T12:00:00+00:00",
        strategy="uniform",
        thermal=ThermalGridSpec(origin_mm=(5.0, 5.0), cell_mm=1.0, shape=(30, 50)),
        path_length_rad=target,
        peak_temp_c=75.0,
        avg_max_temp_c=45.0,
        planning_time_s=0.1,
    )


def bump(plan: Plan, center: tuple[float, float], amplitude: float) -> np.ndarray:
    """A Gaussian hot spot at ``center`` (mm) on the plan's grid, exactly ``amplitude`` K over
    ambient at its hottest cell."""
    spec = plan.thermal
    ny, nx = spec.shape
    x = spec.origin_mm[0] + (np.arange(nx) + 0.5) * spec.cell_mm
    y = spec.origin_mm[1] + (np.arange(ny) + 0.5) * spec.cell_mm
    r2 = (x[None, :] - center[0]) ** 2 + (y[:, None] - center[1]) ** 2
    g = np.exp(-r2 / 18.0)
    return plan.material.ambient_c + amplitude * g / g.max()


def write_synthetic_run(
    path: Path,
    plan: Plan,
    *,
    frame_hz: float = 8.0,
    measured_offset_c: float = 2.0,
    stop_after: int | None = None,
    close: bool = True,
) -> RunLog:
    """A run of ``plan`` through :class:`RunLog` with made-up but exactly known temperatures.

    The predicted sheet maximum is a hot spot at the active segment's midpoint, 50 K over
    ambient during a pass, decaying after it; measured is predicted plus ``measured_offset_c``
    everywhere. With ``stop_after`` the run faults after that command index.
    """
    log = RunLog(path, job_id="test-job", plan=plan, grid_interval_s=0.5)
    t = 0.0
    last_center = (30.0, 20.0)
    stopped = None
    for cmd in plan.commands:
        log.set_time(t, cmd.index)
        if cmd.op != "delay":
            log.event(f"pass start {cmd.index}")
            (x0, y0), (x1, y1) = cmd.segment
            last_center = ((x0 + x1) / 2, (y0 + y1) / 2)
        steps = max(1, int(round(cmd.duration_s * frame_hz)))
        for k in range(steps):
            tk = t + (k + 1) * cmd.duration_s / steps
            amp = 50.0 if cmd.op != "delay" else 50.0 * np.exp(-(tk - t) / 0.5)
            field = bump(plan, last_center, amp)
            log.set_time(tk)
            log.predicted(field, float(field.max()))
            meas = field + measured_offset_c
            log.measured(meas, float(meas.max()))
            log.camera_frame(np.full((12, 16), float(meas.max()), dtype=np.float32))
        t += cmd.duration_s
        if cmd.op != "delay":
            log.set_time(t, cmd.index)
            log.pass_done(cmd)
            log.event(f"pass end {cmd.index}")
        if stop_after is not None and cmd.index >= stop_after:
            stopped = cmd.index
            break
    if stopped is not None:
        log.event(f"ALARM:3 reset while in motion at command {stopped}", level="ERROR")
        if close:
            log.close("failed", "marker alarm 3")
    elif close:
        log.close("completed")
    return log


def write_world_run(
    path: Path,
    plan: Plan,
    perturb: Perturbation,
    *,
    frame_hz: float = 2.0,
    noise_c: float = 0.3,
    seed: int = 0,
    world_cell_mm: float | None = None,
) -> None:
    """A run of ``plan`` on its own timeline in the simulated world (``sim_hw.world``: its own
    finer grid over the plan's sheet, as the controller sets it up, the material perturbed by
    ``perturb``), measured as the controller measures it: the simulated camera's frame
    (footprint, blur, ``noise_c``, seeded) registered onto the plan's grid, through
    :class:`RunLog` (each pass's laser path logged when it ends)."""
    from laserfold.hw.interfaces import Frame
    from laserfold.hw.registration import Registration
    from laserfold.sim_hw.camera import SimThermalCamera
    from laserfold.sim_hw.execution_log import MotionSegment
    from laserfold.sim_hw.world import SimWorld

    spec = plan.thermal
    size = (spec.shape[1] * spec.cell_mm, spec.shape[0] * spec.cell_mm)
    world = SimWorld(spec.origin_mm, size, plan.material, cell_mm=world_cell_mm, perturb=perturb)
    for cmd in plan.commands:
        if cmd.op != "delay":
            (x0, y0), (x1, y1) = cmd.segment
            world.on_record(
                MotionSegment(
                    cmd.start_s,
                    cmd.start_s + cmd.duration_s,
                    x0,
                    y0,
                    x1,
                    y1,
                    cmd.power_w,
                    cmd.index,
                )
            )
    profile = plan.machine.camera
    camera = SimThermalCamera(world, profile, lambda: 0.0, noise_c=noise_c, seed=seed)
    registration = Registration(profile.reference_mm, profile.reference_px)
    log = RunLog(path, job_id="world", plan=plan, grid_interval_s=0.0)
    end = plan.summary.fabrication_time_s
    timeline = [(c.start_s, 0, c) for c in plan.commands]
    timeline += [(c.start_s + c.duration_s, 1, c) for c in plan.commands if c.op != "delay"]
    timeline += [(k / frame_hz, 2, None) for k in range(1, int(end * frame_hz) + 1)]
    for t, kind, cmd in sorted(timeline, key=lambda e: (e[0], e[1])):
        if cmd is not None:
            log.set_time(t, cmd.index)
            if kind == 0:
                log.event(f"start {cmd.op} {cmd.index}")
            else:
                log.laser_path(np.asarray(cmd.segment), cmd.power_w)
            continue
        celsius, valid = camera.render(t)
        field, _ = registration.sample_to_grid(
            Frame(t, celsius, valid, 0), spec.origin_mm, spec.cell_mm, spec.shape
        )
        log.set_time(t)
        log.measured(field, float(np.nanmax(field)))
    log.close("completed")
