"""Validation before anything is sent: hostile plan files are refused with one clear line."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st
from test_plan_check import GOOD, make_plan

from laserfold.controller import validate
from laserfold.controller.validate import MAX_PLAN_BYTES, validate_plan_file, validate_plan_text
from laserfold.planner.errors import InputError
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
    small = MACHINE.model_copy(update={"max_power_w": 10.0})
    with pytest.raises(InputError, match="power-limit"):
        validate_plan_text(GOOD_TEXT, "plan.json", small)
    planned = GOOD_PLAN.machine.t_upper_c
    cold = MACHINE.model_copy(update={"t_upper_c": planned - 10.0})
    with pytest.raises(
        InputError, match=f"t_upper_c = {planned} °C, above this machine's {planned - 10.0} °C"
    ):
        validate_plan_text(GOOD_TEXT, "plan.json", cold)


def test_huge_inputs_are_bounded(monkeypatch: pytest.MonkeyPatch) -> None:
    assert "larger than" in _refused(" " * (MAX_PLAN_BYTES + 1))
    monkeypatch.setattr(validate, "MAX_COMMANDS", 100)
    assert f"{len(GOOD_PLAN.commands)} commands, more than 100" in _refused(GOOD_TEXT)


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
