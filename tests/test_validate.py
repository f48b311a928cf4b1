"""Validation before anything is sent: hostile plan files are refused with one clear line."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from test_plan_check import GOOD, make_plan

from laserfold.controller.validate import MAX_PLAN_BYTES, validate_plan_file, validate_plan_text
from laserfold.planner.errors import InputError
from laserfold.planner.plan_check import check_plan
from laserfold.planner.profiles import Machine

MACHINE = Machine()
GOOD_PLAN = make_plan(GOOD)
GOOD_TEXT = GOOD_PLAN.model_dump_json()
GOOD_DATA = json.loads(GOOD_TEXT)


def _refused(data: object) -> str:
    text = data if isinstance(data, str) else json.dumps(data, allow_nan=True)
    with pytest.raises(InputError) as e:
        validate_plan_text(text, "plan.json", MACHINE)
    message = str(e.value)
    assert message.startswith("plan.json") and "\n" not in message
    return message


def test_a_good_plan_passes() -> None:
    plan = validate_plan_text(GOOD_TEXT, "plan.json", MACHINE)
    assert len(plan.commands) == len(GOOD_PLAN.commands)


def test_file_round_trip_and_unreadable_files(tmp_path: Path) -> None:
    path = tmp_path / "plan.json"
    path.write_text(GOOD_TEXT)
    plan, text = validate_plan_file(path, MACHINE)
    assert text == GOOD_TEXT and plan.summary == GOOD_PLAN.summary
    with pytest.raises(InputError, match="cannot read plan file"):
        validate_plan_file(tmp_path / "missing.json", MACHINE)
    path.write_bytes(b"\xff\xfe{")
    with pytest.raises(InputError, match="not UTF-8"):
        validate_plan_file(path, MACHINE)


def test_wrong_version_truncated_and_wrong_types() -> None:
    assert "expected 'laserfold.plan/1'" in _refused({**GOOD_DATA, "format": "laserfold.plan/2"})
    assert "not valid JSON" in _refused(GOOD_TEXT[: len(GOOD_TEXT) // 2])
    assert "not a plan file" in _refused([1, 2, 3])
    bad = json.loads(GOOD_TEXT)
    bad["commands"][3]["power_w"] = "lots"
    assert "commands.3" in _refused(bad)


def test_nan_and_out_of_range() -> None:
    bad = json.loads(GOOD_TEXT)
    bad["commands"][0]["segment"][0][0] = math.nan
    assert "commands.0" in _refused(bad)
    far = json.loads(GOOD_TEXT)
    for cmd in far["commands"]:
        if cmd["op"] != "delay":
            cmd["segment"] = [[500.0, 40.0], [500.0, 60.0]]
    assert "plan check failed" in _refused(far)


def test_this_machine_limits_apply_not_the_plans() -> None:
    small = MACHINE.model_copy(update={"max_power_w": 5.0})
    with pytest.raises(InputError, match="power-limit"):
        validate_plan_text(GOOD_TEXT, "plan.json", small)
    planned = GOOD_PLAN.machine.t_upper_c
    cold = MACHINE.model_copy(update={"t_upper_c": planned - 10.0})
    with pytest.raises(
        InputError, match=f"t_upper_c = {planned} °C, above this machine's {planned - 10.0} °C"
    ):
        validate_plan_text(GOOD_TEXT, "plan.json", cold)


def test_huge_inputs_are_bounded() -> None:
    assert "larger than" in _refused(" " * (MAX_PLAN_BYTES + 1))


_leaf = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(min_value=-(10**30), max_value=10**30),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=5),
    st.lists(st.floats(allow_nan=True), max_size=3),
)


def _paths(data: object, prefix: tuple = ()) -> list[tuple]:
    out = [prefix]
    if isinstance(data, dict):
        for k, v in data.items():
            out += _paths(v, (*prefix, k))
    elif isinstance(data, list):
        for i, v in enumerate(data[:4]):
            out += _paths(v, (*prefix, i))
    return out


PATHS = [p for p in _paths(GOOD_DATA) if p]


def _set(data: dict, path: tuple, value: object) -> dict:
    copy = json.loads(json.dumps(data))
    node = copy
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    return copy


@given(path=st.sampled_from(PATHS), value=_leaf)
def test_any_single_corruption_is_refused_or_still_a_checked_plan(
    path: tuple, value: object
) -> None:
    """Replace any field by a hostile value: either a clean one-line refusal, or a plan that
    passed the full check (e.g. a string field given another string)."""
    text = json.dumps(_set(GOOD_DATA, path, value), allow_nan=True)
    try:
        validate_plan_text(text, "plan.json", MACHINE)
    except InputError as e:
        assert str(e).startswith("plan.json") and "\n" not in str(e)


@given(cut=st.integers(min_value=0, max_value=len(GOOD_TEXT) - 1))
def test_every_truncation_is_refused(cut: int) -> None:
    _refused(GOOD_TEXT[:cut])


# --- the process and the thermal replay (issue #12) -------------------------------------------
def _first(op: str, data: dict | None = None) -> dict:
    commands = (data or GOOD_DATA)["commands"]
    return next(c for c in commands if c["op"] == op)


def _with(change: object) -> dict:
    """GOOD_DATA with ``change(data)`` applied to a copy."""
    data = json.loads(GOOD_TEXT)
    change(data)  # type: ignore[operator]
    return data


def test_a_fold_pass_at_cut_power_is_refused_naming_it() -> None:
    fold = _first("fold")
    message = _refused(_with(lambda d: d["commands"][fold["index"]].update(power_w=20.0)))
    assert f"command {fold['index']} (fold): 20 W, the material's fold power is 2 W" in message
    # within the machine's limits and the plan checker's rules: only the process refuses it
    assert "plan check" not in message


def test_every_pass_runs_at_its_materials_power_and_speed() -> None:
    cut = _first("cut")
    slow = _refused(_with(lambda d: d["commands"][0].update(speed_mm_s=800.0)))
    assert "command 0 (cut)" in slow and "cut speed is 400 mm/s" in slow
    scaled = _refused(_with(lambda d: d["commands"][cut["index"]].update(power_w=8.08)))
    assert "8.08 W, the material's cut power is 8 W" in scaled
    # a decimal round trip is not a different process
    plan = validate_plan_text(
        json.dumps(_with(lambda d: d["commands"][0].update(power_w=8.0000000001))),
        "plan.json",
        MACHINE,
    )
    assert plan.commands[0].power_w == pytest.approx(8.0)


def test_each_fold_pass_adds_what_the_calibration_gives() -> None:
    passes = [c for c in GOOD_DATA["commands"] if c["op"] == "fold" and c["crease"] == 0]
    a, b = passes[0]["index"], passes[1]["index"]
    assert passes[0]["angle_delta"] != passes[1]["angle_delta"]

    def swap(d: dict) -> None:
        cmds = d["commands"]
        cmds[a]["angle_delta"], cmds[b]["angle_delta"] = (
            cmds[b]["angle_delta"],
            cmds[a]["angle_delta"],
        )

    # the sum is still the target, so only the calibration tells
    message = _refused(_with(swap))
    assert f"command {a} (fold): pass 1 on crease 0 adds" in message
    assert "the fold calibration gives" in message


def test_a_pass_lasts_its_length_at_its_speed() -> None:
    last = GOOD_DATA["commands"][-1]
    assert last["op"] == "cut"

    def longer(d: dict) -> None:
        d["commands"][-1]["duration_s"] += 1.0
        d["summary"]["fabrication_time_s"] += 1.0

    message = _refused(_with(longer))
    assert f"command {last['index']} (cut): lasts" in message and "on this machine" in message


def test_predictions_are_replayed_and_must_agree() -> None:
    fold = _first("fold")
    off = _refused(_with(lambda d: d["commands"][fold["index"]].update(predicted_max_c=25.0)))
    assert f"command {fold['index']} (fold): predicted_max_c 25.0000 °C, the thermal replay" in off
    # physically absurd values do not even reach the replay
    assert "commands.2.cut.predicted_max_c" in _refused(
        _with(lambda d: d["commands"][2].update(predicted_max_c=1.18e21))
    )
    cold = _refused(_with(lambda d: d["commands"][2].update(predicted_max_c=-1.0)))
    assert "command 2 (cut): predicted_max_c -1.0000 °C" in cold
    assert "summary: peak_temp_c" in _refused(
        _with(lambda d: d["summary"].update(peak_temp_c=50.0))
    )


def test_a_plan_whose_replay_passes_t_upper_or_the_hard_limit_is_refused() -> None:
    # the same passes at the default 20 W cut power: consistent in itself, but too hot
    hot = make_plan(GOOD, material=GOOD_PLAN.material.model_copy(update={"cut_power_w": 20.0}))
    assert check_plan(hot) == []
    peak_at = int(np.argmax([c.predicted_max_c > MACHINE.t_upper_c for c in hot.commands]))
    message = _refused(hot.model_dump_json())
    assert f"command {peak_at} (cut): the thermal replay reaches" in message
    assert "above T_u 100 °C" in message
    lenient = MACHINE.model_copy(update={"t_upper_c": 140.0, "t_limit_c": 141.0})
    planned = hot.model_copy(update={"machine": lenient})
    with pytest.raises(InputError, match="above the hard limit 141 °C"):
        validate_plan_text(planned.model_dump_json(), "plan.json", lenient)


def test_the_thermal_grid_must_cover_every_pass() -> None:
    message = _refused(_with(lambda d: d["thermal"].update(origin_mm=[500.0, 500.0])))
    assert "command 0 (cut): pass lies outside the plan's thermal grid" in message
    assert "cells, more than" in _refused(_with(lambda d: d["thermal"].update(shape=[4096, 4096])))


# --- strict types and bounded numbers -------------------------------------------------------
#: a 5000-digit integer (spelled out in the JSON text: Python's own limit is 4300 digits)
LONG = "9" * 5000


@pytest.mark.parametrize(
    ("where", "field"),
    [(("commands", 3), "power_w"), (("commands", 3), "duration_s"), (("commands", 3), "cut")],
)
def test_true_is_not_a_number(where: tuple, field: str) -> None:
    def set_true(d: dict) -> None:
        d[where[0]][where[1]][field] = True

    assert f"commands.3.cut.{field}" in _refused(_with(set_true))


def test_a_crease_id_of_true_is_refused() -> None:
    fold = _first("fold")
    message = _refused(_with(lambda d: d["commands"][fold["index"]].update(crease=True)))
    assert f"commands.{fold['index']}.fold.crease" in message


@pytest.mark.parametrize(
    ("change", "words"),
    [
        (lambda d: d["net"]["mesh"]["vertices"][0].__setitem__(0, 1e308), "net.mesh.vertices.0.0"),
        (lambda d: d["parameters"].update(path=-math.inf), "parameters.path: -inf"),
        (lambda d: d["parameters"].update(grid=LONG), "parameters.grid: an integer of 5000"),
        (lambda d: d["commands"][0].update(index=LONG), "commands.0.index: an integer of 5000"),
        (lambda d: d["commands"][1].update(start_s=math.inf), "commands.1.start_s: inf"),
        (lambda d: d["summary"].update(cuts=2.0), "summary.cuts"),
    ],
)
def test_absurd_numbers_are_refused_naming_the_field(change: object, words: str) -> None:
    text = json.dumps(_with(change), allow_nan=True)
    assert words in _refused(text.replace(f'"{LONG}"', LONG))


# --- the plan file itself -------------------------------------------------------------------
@pytest.mark.parametrize("device", ["/dev/zero", "/dev/urandom"])
def test_a_device_is_not_a_plan_file(device: str) -> None:
    with pytest.raises(InputError, match="not a regular file"):
        validate_plan_file(device, MACHINE)


def test_a_fifo_or_a_directory_is_refused_without_blocking(tmp_path: Path) -> None:
    fifo = tmp_path / "plan.fifo"
    os.mkfifo(fifo)
    with pytest.raises(InputError, match="not a regular file"):
        validate_plan_file(fifo, MACHINE)  # no writer: a blocking open would hang here
    with pytest.raises(InputError, match="not a regular file"):
        validate_plan_file(tmp_path, MACHINE)


def test_a_file_larger_than_the_bound_is_not_read(tmp_path: Path) -> None:
    big = tmp_path / "big.json"
    with open(big, "wb") as f:
        f.truncate(MAX_PLAN_BYTES + 1)  # sparse: costs no disk
    with pytest.raises(InputError, match="larger than 64 MB"):
        validate_plan_file(big, MACHINE)
