"""Plans pinned by a fingerprint: speed work on the planner must not change them.

The fingerprint is the commands' order (op and cut or crease id) with their durations and
the fabrication time, rounded to microseconds (a last-bit difference of another CPU's
vectorised stepping does not change it, a different decision or wait does). When a change is
*meant* to change plans (a policy change), update the pins in the same commit and say why.
"""

from __future__ import annotations

import hashlib
import json
from functools import cache

import pytest

from laserfold.planner.planfile import Plan
from laserfold.planner.profiles import Machine, Material
from laserfold.planner.strategies import Planner
from laserfold.planner.unfold import net_for

MATERIAL, MACHINE = Material(), Machine()
STRATEGIES = ("adaptive", "no-delay", "uniform", "uniform-2s")

#: (model, samples, k, grid) -> strategy -> fingerprint, made by the planner of 2026-12-16
#: (adaptive: after the polar tour, lanes in order of their angle around the root face, and
#: TRY_LANES 6)
PINS = {
    ("open-cube", 8, 4, 50): {
        "adaptive": "0818b23f6319eef6",
        "no-delay": "dc55c35f6ad0ec41",
        "uniform": "9e81bd2e6e39c64e",
        "uniform-2s": "aad19d54aa5bb909",
    },
    ("antenna", 8, 4, 25): {
        "adaptive": "47f8945a3639ccc0",
        "no-delay": "1ac581e28ce696b0",
        "uniform": "595ea29c01f3b598",
        "uniform-2s": "297012e04106e6be",
    },
}


def fingerprint(plan: Plan) -> str:
    rows = [
        (c.op, getattr(c, "cut", None), getattr(c, "crease", None), round(c.duration_s, 6))
        for c in plan.commands
    ]
    rows.append(round(plan.summary.fabrication_time_s, 6))
    return hashlib.sha256(json.dumps(rows).encode()).hexdigest()[:16]


@cache
def planner(model: str, samples: int, k: int, grid: int) -> Planner:
    return Planner(net_for(model, MACHINE), MATERIAL, MACHINE, samples, k, grid, 0)


def plan(key: tuple[str, int, int, int], strategy: str) -> Plan:
    p = planner(*key)
    if strategy == "uniform-2s":
        return p.plan("uniform", uniform_delay_s=2.0).plan
    return p.plan(strategy).plan  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("key", "strategy"),
    [(key, s) for key in PINS for s in STRATEGIES],
)
def test_plans_match_their_pins(key, strategy):
    assert fingerprint(plan(key, strategy)) == PINS[key][strategy]
