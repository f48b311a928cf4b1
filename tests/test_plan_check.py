"""The plan checker accepts a hand-made valid plan and names each defect of hand-made bad ones.

The net is built by hand (not by the unfolder) so that these tests pin the checker's rules
on a layout whose answers are obvious:

    face 3 (y 60-80) above the root, crease 2 (0.4 rad)
    face 2 | face 1 | root (x 40-60, y 40-60)      creases 1 (0.3 rad) and 0 (0.5 rad)
    face 4 (y 20-40) below the root, crease 3 flat (0 rad, never scanned)

Face 2 hangs from face 1, so crease 1 must be finished before crease 0 starts.
"""

from __future__ import annotations

import pytest
from plan_builder import PlanBuilder

from laserfold.planner.netfile import Net
from laserfold.planner.plan_check import check_plan
from laserfold.planner.planfile import Plan, ThermalGridSpec
from laserfold.planner.process import ProcessModel
from laserfold.planner.profiles import FoldCalibration, Machine, Material

SQUARES = {0: (40, 40), 1: (20, 40), 2: (0, 40), 3: (40, 60), 4: (40, 20)}
PARENT = {0: None, 1: 0, 2: 1, 3: 0, 4: 0}
CREASES = [  # id, parent, child, segment, target
    (0, 0, 1, ((40, 40), (40, 60)), 0.5),
    (1, 1, 2, ((20, 40), (20, 60)), 0.3),
    (2, 0, 3, ((40, 60), (60, 60)), 0.4),
    (3, 0, 4, ((40, 40), (60, 40)), 0.0),
]
CUTS = [  # id, segment, face
    (0, ((0, 40), (0, 60)), 2),
    (1, ((0, 40), (20, 40)), 2),
    (2, ((0, 60), (20, 60)), 2),
    (3, ((20, 40), (40, 40)), 1),
    (4, ((20, 60), (40, 60)), 1),
    (5, ((40, 60), (40, 80)), 3),
    (6, ((40, 80), (60, 80)), 3),
    (7, ((60, 60), (60, 80)), 3),
    (8, ((40, 20), (40, 40)), 4),
    (9, ((40, 20), (60, 20)), 4),
    (10, ((60, 20), (60, 40)), 4),
    (11, ((60, 40), (60, 60)), 0),
]
FOLD_PASSES = 3


def make_net() -> Net:
    faces, verts, tris, owner = [], [], [], []
    for fid, (x, y) in SQUARES.items():
        square = [(x, y), (x + 20, y), (x + 20, y + 20), (x, y + 20)]
        faces.append({"id": fid, "polygon": square, "parent": PARENT[fid]})
        base = len(verts)
        verts.extend((px, py, 0.0) for px, py in square)
        tris.extend([(base, base + 1, base + 2), (base, base + 2, base + 3)])
        owner.extend([fid, fid])
    return Net.model_validate(
        {
            "name": "hand-made",
            "faces": faces,
            "creases": [
                {"id": i, "parent": p, "child": c, "segment": s, "target_angle": t}
                for i, p, c, s, t in CREASES
            ],
            "cuts": [{"id": i, "segment": s, "faces": [f]} for i, s, f in CUTS],
            "mesh": {"vertices": verts, "faces": tris, "net_face": owner},
        }
    )


#: the hand-made plans' material: cut passes at 8 W, so that a cut's 12 passes back to back
#: stay under T_u (76 °C in the replay of GOOD), and a fold calibration (16° after 2 passes,
#: 30° after 3) that takes every scanned crease of this net in exactly FOLD_PASSES passes: the
#: plans are what the process model gives, and the controller's validation accepts them
TEST_MATERIAL = Material(
    cut_power_w=8.0, fold_calibration=FoldCalibration(passes=[0, 2, 3], angle_deg=[0, 16, 30])
)


def make_plan(
    steps: list[tuple[str, int]],
    machine: Machine | None = None,
    material: Material = TEST_MATERIAL,
) -> Plan:
    """A plan running ``steps`` (("cut", id) = all its passes, ("fold", id) = all its passes,
    ("delay", tenths of s)) back to back with correct travel gaps, the calibration's angle per
    pass, the thermal replay's predictions and a consistent summary: a plan the controller's
    validation accepts."""
    net = make_net()
    b = PlanBuilder(net, material, machine or Machine())
    process = ProcessModel(b.material, b.machine)
    creases = {c.id: c for c in net.creases}
    cuts = {c.id: c for c in net.cuts}
    for kind, ident in steps:
        if kind == "cut":
            for _ in range(b.material.cut_passes):
                b.travel_to(cuts[ident].segment[0])
                b.cut(ident, cuts[ident].segment, predicted_max_c=30.0)
        elif kind == "fold":
            c = creases[ident]
            deltas = process.fold_angle_deltas(c.target_angle)
            assert len(deltas) == FOLD_PASSES
            for delta in deltas:
                b.travel_to(c.segment[0])
                b.fold(ident, c.segment, delta, predicted_max_c=30.0)
        else:
            b.delay(ident / 10, predicted_max_c=30.0)
    return b.replayed_plan(
        created="2026-01-01T00:00:00Z",
        strategy="hand-made",
        thermal=ThermalGridSpec(origin_mm=(0, 0), cell_mm=1.0, shape=(100, 100)),
    )


GOOD = [
    ("cut", 0), ("cut", 1), ("cut", 2), ("fold", 1),
    ("delay", 15),
    ("cut", 3), ("cut", 4), ("fold", 0),
    ("cut", 5), ("cut", 6), ("cut", 7), ("fold", 2),
    ("cut", 8), ("cut", 9), ("cut", 10), ("cut", 11),
]  # fmt: skip


def names(plan: Plan) -> set[str]:
    return {p.name for p in check_plan(plan)}


def test_a_valid_plan_has_no_problems():
    assert check_plan(make_plan(GOOD)) == []


def test_fold_before_the_cuts_that_free_its_subtree():
    steps = [s for s in GOOD if s != ("cut", 4)] + [("cut", 4)]
    problems = check_plan(make_plan(steps))
    assert [p.name for p in problems] == ["fold-before-cut"] * FOLD_PASSES
    assert "crease 0" in problems[0].message and "[4]" in problems[0].message


def test_parent_crease_before_its_child_breaks_the_workplane_order():
    steps = [("cut", c) for c in range(12)] + [("fold", 0), ("fold", 1), ("fold", 2)]
    problems = check_plan(make_plan(steps))
    assert {p.name for p in problems} == {"workplane-order"}
    assert "ancestor crease(s) [0]" in problems[0].message


def test_angles_that_do_not_add_up():
    plan = make_plan(GOOD)
    last_fold = max(i for i, c in enumerate(plan.commands) if c.op == "fold" and c.crease == 2)
    plan.commands[last_fold].angle_delta *= 0.5
    problems = check_plan(plan)
    assert [p.name for p in problems] == ["angle-sum"] and "crease 2" in problems[0].message
    plan.commands[last_fold].angle_delta = -0.1
    assert names(plan) == {"angle-sign", "angle-sum"}


def test_missing_fold_and_missing_cut_passes():
    assert names(make_plan([s for s in GOOD if s != ("fold", 2)])) == {"angle-sum"}
    assert names(make_plan([s for s in GOOD if s != ("cut", 11)])) == {"cut-passes"}


def test_outside_the_work_area_and_over_the_machine_limits():
    small = Machine(work_area_size_mm=(70.0, 70.0))
    problems = check_plan(make_plan(GOOD, small))
    assert {p.name for p in problems} == {"outside-work-area"}
    assert all(p.index is not None for p in problems)
    plan = make_plan(GOOD)
    plan.commands[0].power_w = 25.0
    plan.commands[1].speed_mm_s = 5000.0
    assert names(plan) == {"power-limit", "speed-limit"}


def test_commands_naming_what_the_net_does_not_have():
    plan = make_plan(GOOD)
    fold = next(c for c in plan.commands if c.op == "fold")
    fold.crease = 3
    assert "flat-crease" in names(plan)
    fold.crease = 42
    assert "unknown-crease" in names(plan)
    cut = plan.commands[0]
    cut.segment = ((0, 0), (10, 10))
    assert "segment-mismatch" in names(plan)
    cut.cut = 99
    assert "unknown-cut" in names(plan)


def test_timeline_overlap_travel_delay_and_summary():
    plan = make_plan(GOOD)
    plan.commands[5].start_s -= 0.05
    assert names(plan) == {"timeline"}
    plan = make_plan(GOOD)
    delay = next(c for c in plan.commands if c.op == "delay")
    delay.seconds = 0.5
    assert names(plan) == {"timeline"}
    plan = make_plan(GOOD)
    plan.commands[3].index = 7
    assert names(plan) == {"timeline"}
    plan = make_plan(GOOD)
    plan.summary.fabrication_time_s += 1.0
    plan.summary.folds += 1
    problems = check_plan(plan)
    assert [p.name for p in problems] == ["summary", "summary"]


def test_a_travel_move_needs_its_time():
    # the first pass of cut 1 starts 20 mm from the end of cut 0's last pass
    plan = make_plan(GOOD)
    first_of_cut_1 = next(c for c in plan.commands if c.op == "cut" and c.cut == 1)
    shift = 0.5 * 20.0 / plan.machine.travel_speed_mm_s
    for c in plan.commands[first_of_cut_1.index :]:
        c.start_s -= shift
    plan.summary.fabrication_time_s -= shift
    problems = check_plan(plan)
    assert [(p.name, p.index) for p in problems] == [("timeline", first_of_cut_1.index)]
    assert "travel" in problems[0].message


@pytest.mark.parametrize("problem", check_plan(make_plan(GOOD[:4])))
def test_problems_print_as_one_line(problem):
    assert "\n" not in str(problem) and str(problem).startswith(problem.name)
