"""The cut lead (``laserfold plan --cut-lead``): how early the adaptive rule starts the cuts
that free a crease, recorded in the plan and held to it by the plan checker."""

from __future__ import annotations

import json
from functools import cache
from pathlib import Path

import pytest
from typer.testing import CliRunner

import laserfold.controller.cli_plan  # noqa: F401  (registers plan and compare)
from laserfold.controller.cli_common import app
from laserfold.controller.cli_plan import PLANNER_OPTIONS
from laserfold.planner.local_planner import CUT_LEAD_LEVELS
from laserfold.planner.plan_check import check_plan
from laserfold.planner.planfile import Plan, load_plan
from laserfold.planner.profiles import Machine, Material
from laserfold.planner.strategies import Planner
from laserfold.planner.unfold import net_for

MATERIAL, MACHINE = Material(), Machine()
SMALL = ["--samples", "5", "--k", "3", "--grid", "20", "--check-refine", "0"]


@cache
def antenna_plan(lead: int | str) -> Plan:
    """The antenna (13 creases deep) planned with a cut lead, small and coarse."""
    planner = Planner(net_for("antenna", MACHINE), MATERIAL, MACHINE, 4, 3, 16, 0, cut_lead=lead)  # type: ignore[arg-type]
    return planner.plan("adaptive").plan


def first_cuts(plan: Plan) -> dict[int, int]:
    out: dict[int, int] = {}
    for c in plan.commands:
        if c.op == "cut":
            out.setdefault(c.cut, c.index)  # type: ignore[union-attr]
    return out


def relabelled(plan: Plan, lead: int | str | None) -> Plan:
    return plan.model_copy(update={"parameters": {**plan.parameters, "cut_lead_levels": lead}})


@pytest.mark.parametrize("lead", [0, 2, 5, "all"])
def test_plans_with_any_lead_record_it_and_pass_the_checker(lead):
    plan = antenna_plan(lead)
    assert plan.parameters["cut_lead_levels"] == lead
    assert check_plan(plan) == []
    assert plan.summary.peak_temp_c <= MACHINE.t_upper_c


def test_a_larger_lead_starts_cuts_earlier_and_the_checker_holds_a_plan_to_its_own():
    late, early = antenna_plan(0), antenna_plan(5)
    assert sum(first_cuts(early).values()) < sum(first_cuts(late).values())
    # recorded as a smaller lead than it was made with, the plan is refused on a cut command
    problems = check_plan(relabelled(early, 0))
    assert problems and {p.name for p in problems} == {"cut-lead"}
    assert all(early.commands[p.index].op == "cut" for p in problems)  # type: ignore[index]
    assert "cut_lead_levels is 0" in str(problems[0]) and "command " in str(problems[0])
    # every cut at its edge's start breaks a lead of 5, and 'all' allows it
    assert {p.name for p in check_plan(relabelled(antenna_plan("all"), 5))} == {"cut-lead"}
    assert check_plan(relabelled(early, "all")) == []


def test_the_fixed_delay_rules_cut_as_late_as_possible_and_a_plan_without_a_lead_is_not_held():
    planner = Planner(net_for("antenna", MACHINE), MATERIAL, MACHINE, 4, 3, 16, 0, cut_lead=5)
    plan = planner.plan("no-delay").plan
    assert plan.parameters["cut_lead_levels"] is None  # held to a lead of 0
    assert check_plan(plan) == []
    early = antenna_plan(5)
    old = early.model_copy(
        update={"parameters": {k: v for k, v in early.parameters.items() if k != "cut_lead_levels"}}
    )
    assert check_plan(old) == []
    assert {p.name for p in check_plan(relabelled(early, None))} == {"cut-lead"}


@pytest.mark.parametrize("lead", [1, 2, 5])
def test_each_lead_starts_some_cut_earlier_than_the_lead_below_it_allows(lead):
    # lead 1 is not lead 0 (the paper's rule): every level of lead moves some cut earlier
    assert {p.name for p in check_plan(relabelled(antenna_plan(lead), lead - 1))} == {"cut-lead"}


def test_validation_refuses_a_plan_that_cuts_earlier_than_its_lead(tmp_path: Path):
    from laserfold.controller.validate import validate_plan_text
    from laserfold.planner.errors import InputError
    from laserfold.planner.planfile import save_plan

    path = tmp_path / "plan.json"
    save_plan(antenna_plan(5), path)
    assert validate_plan_text(path.read_text(), "plan.json", MACHINE).commands
    save_plan(relabelled(antenna_plan(5), 2), path)
    with pytest.raises(InputError, match=r"plan check failed: cut-lead: command \d+: cut \d+"):
        validate_plan_text(path.read_text(), "plan.json", MACHINE)


def test_the_default_is_the_planners_and_is_recorded(tmp_path: Path):
    assert PLANNER_OPTIONS["cut_lead"][1].default == str(CUT_LEAD_LEVELS)
    out = tmp_path / "plan.json"
    r = CliRunner().invoke(app, ["plan", "open-cube", "-o", str(out), *SMALL, "--json"])
    assert r.exit_code == 0, r.output
    assert load_plan(out).parameters["cut_lead_levels"] == CUT_LEAD_LEVELS


def test_plan_takes_a_cut_lead_and_records_it(tmp_path: Path):
    out = tmp_path / "plan.json"
    r = CliRunner().invoke(
        app, ["plan", "open-cube", "-o", str(out), *SMALL, "--cut-lead", "all", "--json"]
    )
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["peak_temp_c"] <= MACHINE.t_upper_c
    plan = load_plan(out)
    assert plan.parameters["cut_lead_levels"] == "all" and check_plan(plan) == []


@pytest.mark.parametrize("value", ["-1", "two", "1.5", ""])
def test_bad_cut_leads_exit_2_naming_the_option(tmp_path: Path, value: str):
    out = tmp_path / "plan.json"
    r = CliRunner().invoke(app, ["plan", "open-cube", "-o", str(out), *SMALL, "--cut-lead", value])
    assert r.exit_code == 2
    assert "--cut-lead must be a number of levels >= 0 or 'all'" in r.output
    assert not out.exists()


def test_the_planner_refuses_a_bad_lead():
    with pytest.raises(ValueError, match="cut lead"):
        Planner(net_for("tetrahedron", MACHINE), MATERIAL, MACHINE, 3, 2, 12, 0, cut_lead=-1)
