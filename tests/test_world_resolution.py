"""The simulated world does not share the planner's blind spot: a plan that is safe only on its
own coarse cells shows hotter on the world's camera than the plan predicted.

The plan: a tongue of scrap 0.5 mm wide, between two cuts 0.5 mm apart and closed at one end
(each cut through after its 12 passes, with delays), then fold passes along a crease 1 mm
beside it. On 2 mm cells the two cuts cross the same links: the tongue does not exist, the heat
the beam's flank puts into it spreads into the sheet, and the twin's prediction stays under
T_u. The world, on 0.25 mm cells, has the tongue: isolated on three sides it gathers heat
pass after pass, far over the hard limit, and the camera sees it over T_u.
"""

from __future__ import annotations

import numpy as np
from plan_builder import PlanBuilder

from laserfold.controller.twin import Twin
from laserfold.hw.interfaces import Frame
from laserfold.hw.registration import Registration
from laserfold.planner.netfile import Cut, Face, Net, SourceMesh
from laserfold.planner.planfile import Plan, ThermalGridSpec
from laserfold.planner.profiles import Machine, Material
from laserfold.sim_hw.camera import SimThermalCamera
from laserfold.sim_hw.execution_log import MotionSegment
from laserfold.sim_hw.world import WORLD_CELL_MM, SimWorld

FACE = [(10.0, 10.0), (30.0, 10.0), (30.0, 20.0), (10.0, 20.0)]
A = ((10.0, 20.0), (30.0, 20.0))  # the part's edge
B = ((10.0, 20.5), (30.0, 20.5))  # 0.5 mm beyond it
C = ((30.0, 20.0), (30.0, 20.5))  # closing the tongue's free end
CREASE = ((10.0, 19.0), (30.0, 19.0))


def tongue_plan(cell_mm: float) -> Plan:
    net = Net(
        name="tongue",
        faces=[Face(id=0, polygon=FACE, parent=None)],
        creases=[],
        cuts=[Cut(id=0, segment=A, faces=[0])],
        mesh=SourceMesh(
            vertices=[(10, 10, 0), (30, 10, 0), (30, 20, 0), (10, 20, 0)],
            faces=[(0, 1, 2), (0, 2, 3)],
            net_face=[0, 0],
        ),
    )
    material = Material()
    b = PlanBuilder(net, material, Machine())
    for segment in (B, C, A):
        for _ in range(material.cut_passes):
            b.cut(0, segment, predicted_max_c=60.0)
            b.delay(1.5, 40.0)
    for _ in range(20):
        b.fold(0, CREASE, angle_delta=0.05, predicted_max_c=70.0)
        b.delay(0.3, 40.0)
    b.delay(5.0, 30.0)
    n = round(32.0 / cell_mm)
    return b.plan(
        created="2026-12-12T12:00:00+00:00",
        strategy="uniform",
        thermal=ThermalGridSpec(origin_mm=(4.0, 4.0), cell_mm=cell_mm, shape=(n, n)),
        path_length_rad=0.8,
        peak_temp_c=99.0,
        avg_max_temp_c=45.0,
        planning_time_s=0.1,
    )


def measured_peak(plan: Plan, world_cell_mm: float) -> tuple[float, float]:
    """The world's true peak and the camera's peak registered on the plan's grid (°C), for a
    world on ``world_cell_mm`` cells over the plan's sheet running the plan's timeline."""
    spec = plan.thermal
    size = (spec.shape[1] * spec.cell_mm, spec.shape[0] * spec.cell_mm)
    world = SimWorld(spec.origin_mm, size, plan.material, cell_mm=world_cell_mm)
    for cmd in plan.commands:
        if cmd.op != "delay":
            (x0, y0), (x1, y1) = cmd.segment
            end = cmd.start_s + cmd.duration_s
            world.on_record(MotionSegment(cmd.start_s, end, x0, y0, x1, y1, cmd.power_w, 1))
    profile = plan.machine.camera
    camera = SimThermalCamera(world, profile, lambda: 0.0, noise_c=0.0)
    registration = Registration(profile.reference_mm, profile.reference_px)
    peak = -np.inf
    for t in np.arange(0.1, plan.summary.fabrication_time_s, 0.1):
        image, valid = camera.render(float(t))
        grid, _ = registration.sample_to_grid(
            Frame(float(t), image, valid, 0), spec.origin_mm, spec.cell_mm, spec.shape
        )
        peak = max(peak, float(np.nanmax(grid)))
    return world.peak_c, peak


def predicted_peak(plan: Plan) -> float:
    twin = Twin(plan)
    peak = twin.state.max_c
    for cmd in plan.commands:
        twin.execute(cmd, cmd.start_s, cmd.start_s + cmd.duration_s)
        peak = max(peak, twin.state.max_c)
    return float(peak)


def test_a_plan_safe_only_on_its_coarse_grid_shows_hotter_on_the_world() -> None:
    plan = tongue_plan(cell_mm=2.0)
    machine = plan.machine
    predicted = predicted_peak(plan)
    assert predicted <= machine.t_upper_c  # safe, on its own cells
    # a world on the plan's own cells shares the blind spot: the camera sees less than the
    # prediction (its pixels average the line)
    _, blind = measured_peak(plan, world_cell_mm=2.0)
    assert blind < predicted
    # the default world resolves the tongue: its true peak passes the hard limit, and the
    # camera's reading on the plan's grid passes T_u and the prediction
    assert WORLD_CELL_MM == 0.25
    true_peak, seen = measured_peak(plan, world_cell_mm=WORLD_CELL_MM)
    assert true_peak > machine.t_limit_c
    assert seen > machine.t_upper_c + 2.0 and seen > predicted + 3.0
    assert seen > blind + 10.0
