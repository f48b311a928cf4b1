"""The simulated world: true physics from the marker's execution records, at their times."""

import threading
from pathlib import Path

import numpy as np
import pytest

from laserfold.planner.profiles import Material
from laserfold.sim_hw.execution_log import DeviceEvent, LogWriter, MotionSegment
from laserfold.sim_hw.world import KerfTracker, Perturbation, SimWorld

ADIABATIC = Material(convection_w_m2k=0.0, cut_passes=3)


def stored_joules(world: SimWorld, field: np.ndarray) -> float:
    m = world.material
    cell_m3 = (world.cell_mm * 1e-3) ** 2 * m.thickness_mm * 1e-3
    return float(np.sum(field - m.ambient_c) * cell_m3 * m.density_kg_m3 * m.specific_heat_j_kgk)


def pass_records(
    t0: float, p: tuple, q: tuple, power_w: float, speed: float, slices: int = 1, line: int = 1
) -> list[MotionSegment]:
    """One straight pass as the device reports it: consecutive slices at constant speed."""
    (x0, y0), (x1, y1) = p, q
    duration = float(np.hypot(x1 - x0, y1 - y0)) / speed
    out = []
    for k in range(slices):
        a, b = k / slices, (k + 1) / slices
        out.append(
            MotionSegment(
                t0 + a * duration,
                t0 + b * duration,
                x0 + a * (x1 - x0),
                y0 + a * (y1 - y0),
                x0 + b * (x1 - x0),
                y0 + b * (y1 - y0),
                power_w,
                line,
            )
        )
    return out


def test_a_pass_deposits_the_absorbed_energy() -> None:
    world = SimWorld((0, 0), (40, 30), ADIABATIC, cell_mm=1.0)
    world.feed(pass_records(1.0, (5, 15), (35, 15), 2.0, 30.0, slices=10))
    field = world.field_at(3.0)
    absorbed = ADIABATIC.absorptivity * 2.0 * 1.0  # 30 mm at 30 mm/s: one second at 2 W
    assert stored_joules(world, field) == pytest.approx(absorbed, rel=0.01)
    assert world.peak_c > ADIABATIC.ambient_c + 5


def test_travel_and_device_events_carry_no_heat() -> None:
    world = SimWorld((0, 0), (40, 30), ADIABATIC)
    world.on_record(MotionSegment(0.0, 0.1, 0, 0, 30, 20, 0.0, 1))
    world.on_record(DeviceEvent(0.1, "laser_off"))
    assert np.all(world.field_at(1.0) == ADIABATIC.ambient_c)


def test_slicing_and_frames_mid_pass_do_not_change_the_result() -> None:
    whole = SimWorld((0, 0), (40, 30), Material())
    whole.feed(pass_records(0.0, (5, 10), (35, 20), 2.0, 30.0, slices=1))
    sliced = SimWorld((0, 0), (40, 30), Material())
    sliced.feed(pass_records(0.0, (5, 10), (35, 20), 2.0, 30.0, slices=7))
    watched = SimWorld((0, 0), (40, 30), Material())
    watched.feed(pass_records(0.0, (5, 10), (35, 20), 2.0, 30.0, slices=3))
    for t in np.arange(0.05, 1.2, 0.115):  # frames at 8.7 Hz while the pass runs
        watched.field_at(float(t))
    reference = whole.field_at(2.0)
    rise = reference.max() - Material().ambient_c
    for other in (sliced, watched):
        assert np.max(np.abs(other.field_at(2.0) - reference)) < 0.02 * rise


def test_a_record_arriving_after_a_frame_is_still_applied_at_its_time() -> None:
    early = SimWorld((0, 0), (40, 30), Material())
    records = pass_records(2.0, (5, 15), (35, 15), 2.0, 30.0, slices=4)
    early.feed(records)
    late = SimWorld((0, 0), (40, 30), Material())
    late.feed(records[:2])
    late.field_at(3.0)  # a frame rendered past the records not yet received
    late.feed(records[2:])
    np.testing.assert_allclose(late.field_at(5.0), early.field_at(5.0), atol=1e-9)
    assert late.late_records == 0


def test_out_of_order_records_are_applied_late_and_counted() -> None:
    world = SimWorld((0, 0), (40, 30), ADIABATIC)
    world.feed(pass_records(5.0, (5, 15), (35, 15), 2.0, 30.0))
    world.field_at(7.0)
    world.feed(pass_records(1.0, (5, 5), (35, 5), 2.0, 30.0))  # older than what was committed
    field = world.field_at(9.0)
    assert world.late_records == 1
    assert stored_joules(world, field) == pytest.approx(2 * 0.35 * 2.0, rel=0.01)


def test_cooling_between_records() -> None:
    world = SimWorld((0, 0), (40, 30), Material())
    world.feed(pass_records(0.0, (5, 15), (35, 15), 2.0, 30.0))
    hot, cooler = world.field_at(1.0).max(), world.field_at(10.0).max()
    assert Material().ambient_c < cooler < hot


def cut_world(passes: int, heat_left: bool) -> SimWorld:
    """A 40 x 20 mm sheet cut ``passes`` times along x = 20, alternating directions, then
    (optionally) heated on the left part only."""
    world = SimWorld((0, 0), (40, 20), ADIABATIC, cell_mm=1.0)
    for k in range(passes):
        p, q = ((20, 0), (20, 20)) if k % 2 == 0 else ((20, 20), (20, 0))
        world.feed(pass_records(k * 0.5, p, q, 20.0, 100.0, slices=2))
    if heat_left:
        world.feed(pass_records(5.0, (5, 10), (12, 10), 2.0, 30.0))
    return world


def test_a_cut_goes_through_after_cut_passes_and_then_blocks_conduction() -> None:
    two = cut_world(2, heat_left=False)
    two.field_at(1.5)
    assert two.cuts_through() == []
    three = cut_world(3, heat_left=False)
    three.field_at(1.6)
    (through,) = three.cuts_through()
    assert through[0][0] == pytest.approx(20.0) and through[1][0] == pytest.approx(20.0)
    assert sorted([through[0][1], through[1][1]]) == pytest.approx([0.0, 20.0])

    # heating the left part reaches the right part only while they are joined
    right = np.s_[:, 21:]  # cells right of x = 21 mm
    cut_heated = cut_world(3, heat_left=True).field_at(40.0)[right]
    cut_alone = cut_world(3, heat_left=False).field_at(40.0)[right]
    assert np.max(np.abs(cut_heated - cut_alone)) < 1e-3  # the cooling solver's tolerance
    joined_heated = cut_world(2, heat_left=True).field_at(40.0)[right]
    joined_alone = cut_world(2, heat_left=False).field_at(40.0)[right]
    assert np.min(joined_heated - joined_alone) > 0.05


def test_kerf_tracker_counts_what_each_pass_crossed() -> None:
    kerfs = KerfTracker(passes_needed=2, step_mm=0.5)
    assert kerfs.add((0, 0), (10, 0)) == []
    # the second pass comes in two slices in the other direction and stops half way
    assert kerfs.add((10, 0), (6, 0)) == [((6.0, 0.0), (10.0, 0.0))]
    assert kerfs.add((6, 0.005), (4, 0.005)) == [((4.0, 0.0), (6.0, 0.0))]
    assert kerfs.through() == [((4.0, 0.0), (10.0, 0.0))]
    # a cut ending between samples is through all the way to where its passes ended
    corner = KerfTracker(passes_needed=1, step_mm=0.5)
    assert corner.add((0, 0), (0, 10.2)) == [((0.0, 0.0), (0.0, 10.2))]
    # a parallel line 1 mm away is another kerf; a crossing line too
    assert kerfs.add((0, 1), (10, 1)) == []
    assert kerfs.add((5, -5), (5, 5)) == []
    assert len(kerfs.kerfs) == 3


def test_perturbation_changes_the_true_parameters() -> None:
    world = SimWorld(
        (0, 0),
        (40, 30),
        Material(),
        perturb=Perturbation(absorptivity_scale=1.2, convection_scale=0.5),
    )
    assert world.material.absorptivity == pytest.approx(0.42)
    assert world.material.convection_w_m2k == pytest.approx(5.0)
    with pytest.raises(ValueError, match="above 1"):
        Perturbation(absorptivity_scale=3.0).apply(Material())
    with pytest.raises(ValueError, match="positive"):
        Perturbation(convection_scale=0.0)


def test_more_absorptivity_means_a_hotter_sheet() -> None:
    hot = SimWorld((0, 0), (40, 30), ADIABATIC, perturb=Perturbation(absorptivity_scale=1.5))
    nominal = SimWorld((0, 0), (40, 30), ADIABATIC)
    for w in (hot, nominal):
        w.feed(pass_records(0.0, (5, 15), (35, 15), 2.0, 30.0))
    ratio = stored_joules(hot, hot.field_at(2.0)) / stored_joules(nominal, nominal.field_at(2.0))
    assert ratio == pytest.approx(1.5, rel=1e-3)


def test_records_from_another_thread(tmp_path: Path) -> None:
    records = []
    for k in range(6):
        records += pass_records(k * 1.5, (5, 5 + 3 * k), (35, 5 + 3 * k), 2.0, 30.0, slices=10)
    sequential = SimWorld((0, 0), (40, 30), Material())
    sequential.feed(records)
    expected = sequential.field_at(12.0)

    threaded = SimWorld((0, 0), (40, 30), Material())

    def device() -> None:
        for record in records:
            threaded.on_record(record)

    thread = threading.Thread(target=device)
    thread.start()
    t = 0.0
    while thread.is_alive():  # frames rendered while records arrive
        threaded.field_at(t)
        t = min(t + 0.05, 9.0)
    thread.join()
    rise = expected.max() - Material().ambient_c
    assert np.max(np.abs(threaded.field_at(12.0) - expected)) < 0.02 * rise

    log = tmp_path / "exec.jsonl"
    writer = LogWriter(log)
    for record in records:
        writer.write(record)
    writer.close()
    from_log = SimWorld((0, 0), (40, 30), Material())
    from_log.feed_log(log)
    np.testing.assert_allclose(from_log.field_at(12.0), expected, atol=1e-9)


def test_cutting_out_a_net_isolates_the_part_from_the_scrap() -> None:
    from shapely.geometry import Point, Polygon
    from shapely.ops import unary_union

    from laserfold.planner.profiles import Machine
    from laserfold.planner.unfold import net_for

    net = net_for("open-cube", Machine())
    part = unary_union([Polygon(f.polygon) for f in net.faces])
    lo = np.min([p for f in net.faces for p in f.polygon], axis=0) - 5.0
    hi = np.max([p for f in net.faces for p in f.polygon], axis=0) + 5.0

    def world_after(heat_inside: bool) -> np.ndarray:
        world = SimWorld(lo, hi - lo, ADIABATIC, cell_mm=1.0)
        t = 0.0
        for cut in net.cuts:  # diagonal and straight edges, meeting at the net's corners
            for k in range(ADIABATIC.cut_passes):
                p, q = cut.segment if k % 2 == 0 else cut.segment[::-1]
                world.feed(pass_records(t, p, q, 20.0, 100.0, slices=3))
                t += float(np.hypot(*np.subtract(q, p))) / 100.0 + 0.05
        if heat_inside:
            c = part.centroid
            world.feed(pass_records(t + 1, (c.x - 5, c.y), (c.x + 5, c.y), 2.0, 30.0))
        field = world.field_at(t + 40.0)
        assert len(world.cuts_through()) == len(net.cuts)
        return field

    heated, cold = world_after(True), world_after(False)
    ny, nx = heated.shape
    scrap = np.array(
        [
            [part.distance(Point(lo[0] + i + 0.5, lo[1] + j + 0.5)) > 1.0 for i in range(nx)]
            for j in range(ny)
        ]
    )
    inside = np.array(
        [
            [part.contains(Point(lo[0] + i + 0.5, lo[1] + j + 0.5)) for i in range(nx)]
            for j in range(ny)
        ]
    )
    assert np.min(heated[inside] - cold[inside]) > 0.05  # the heat spread over the whole part
    assert np.max(np.abs(heated[scrap] - cold[scrap])) < 1e-3  # and none of it left the part


def test_the_world_agrees_with_the_planners_model_on_a_job() -> None:
    """Same physics, finer grid: on the open cube's cuts and folds at their planned times the
    world's sheet maximum follows the planner's model within a few percent of the rise."""
    from laserfold.planner.planfile import CutCommand, DelayCommand, FoldCommand
    from laserfold.planner.profiles import Machine
    from laserfold.planner.thermal import ThermalGrid, ThermalModel, simulate_commands
    from laserfold.planner.unfold import net_for

    material = Material(cut_passes=3)
    net = net_for("open-cube", Machine())
    commands: list[CutCommand | FoldCommand | DelayCommand] = []
    t = 0.0

    def add(make: type, duration: float, **fields: object) -> None:
        nonlocal t
        commands.append(
            make(index=len(commands), start_s=t, duration_s=duration, predicted_max_c=0.0, **fields)
        )
        t += duration

    for crease in net.creases:
        for _ in range(4):
            seg = crease.segment
            add(FoldCommand, float(np.hypot(*np.subtract(*seg))) / 30.0, crease=crease.id,
                segment=seg, power_w=2.0, speed_mm_s=30.0, angle_delta=0.01)  # fmt: skip
            add(DelayCommand, 0.5, seconds=0.5)
    for cut in net.cuts:
        for _ in range(material.cut_passes):
            add(CutCommand, float(np.hypot(*np.subtract(*cut.segment))) / 100.0, cut=cut.id,
                segment=cut.segment, power_w=20.0, speed_mm_s=100.0)  # fmt: skip
        add(DelayCommand, 0.3, seconds=0.3)

    grid = ThermalGrid.for_net(net)
    model = ThermalModel(grid, material, cuts={c.id: c.segment for c in net.cuts})
    history = simulate_commands(model, commands)
    ny, nx = grid.shape
    world = SimWorld(grid.origin_mm, (nx * grid.cell_mm, ny * grid.cell_mm), material)
    for c in commands:
        if not isinstance(c, DelayCommand):
            (x0, y0), (x1, y1) = c.segment
            world.on_record(
                MotionSegment(c.start_s, c.start_s + c.duration_s, x0, y0, x1, y1, c.power_w, 0)
            )
    ends = [c.start_s + c.duration_s for c in commands]
    measured = np.array([world.field_at(e).max() for e in ends])
    predicted = np.asarray(history.command_end_c)
    assert grid.cell_mm > 1.2  # the world (1 mm) is the finer of the two
    assert predicted.max() > 60.0  # a job that heats the sheet
    relative = (measured - predicted) / (predicted - material.ambient_c)
    assert abs(float(np.mean(measured - predicted))) < 1.0
    # within a few percent of the rise: the cut peaks (150+ °C) depend most on resolution
    assert float(np.sqrt(np.mean(relative**2))) < 0.05
    assert len(world.cuts_through()) == len(net.cuts)


def test_an_earlier_frame_after_a_later_one_changes_nothing() -> None:
    world = SimWorld((0, 0), (40, 30), ADIABATIC)
    world.feed(pass_records(0.0, (5, 15), (35, 15), 2.0, 30.0, slices=4))
    late = world.field_at(0.8)
    world.feed(pass_records(0.6, (5, 5), (35, 5), 2.0, 30.0))  # late: it began before 0.8
    np.testing.assert_allclose(world.field_at(0.5), late)  # the past is not rewritten
    assert world.late_records == 0  # not yet applied
    world.field_at(3.0)
    # the beam cannot be in two places: the late pass and what overlaps it are applied late
    assert world.late_records == 2
    assert stored_joules(world, world.field_at(3.0)) == pytest.approx(2 * 0.7, rel=0.01)
