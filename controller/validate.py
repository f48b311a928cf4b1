"""Everything a plan must pass before a single byte reaches the marker.

In order, cheapest first, the first failure wins and becomes one :class:`InputError` line:

1. size: the text is bounded before it is parsed (a huge file is refused, not loaded);
2. format version and schema (``parse_plan``: types, finite numbers, unknown keys);
3. the command count is bounded, and the plan's thresholds are no looser than this machine's
   (a plan made for a higher T_u would heat the sheet past what this machine allows);
4. the independent plan checker (order, angles, cut passes, timeline), run against *this*
   machine's profile so the work area, power and speed limits are the real machine's, not the
   ones written into the file.

Validation is pure: it never opens a device, so refusal costs no traffic.
"""

from __future__ import annotations

from pathlib import Path

from laserfold.planner.errors import InputError
from laserfold.planner.plan_check import check_plan
from laserfold.planner.planfile import Plan, parse_plan
from laserfold.planner.profiles import Machine

#: a plan of the 190-triangle antenna is a few MB; 64 MB leaves room and bounds memory
MAX_PLAN_BYTES = 64 * 1024 * 1024
#: far more commands than any net needs (hundreds of creases × ~80 passes)
MAX_COMMANDS = 500_000


def validate_plan_text(text: str, source: str, machine: Machine) -> Plan:
    """The plan in ``text`` if it may run on ``machine``; else :class:`InputError`."""
    if len(text) > MAX_PLAN_BYTES:
        raise InputError(f"{source}: plan is larger than {MAX_PLAN_BYTES // 2**20} MB")
    plan = parse_plan(text, source)
    if not plan.commands:
        raise InputError(f"{source}: plan has no commands")
    if len(plan.commands) > MAX_COMMANDS:
        raise InputError(f"{source}: {len(plan.commands)} commands, more than {MAX_COMMANDS}")
    for key in ("t_upper_c", "t_lower_c", "t_limit_c"):
        planned, here = getattr(plan.machine, key), getattr(machine, key)
        if planned > here:
            raise InputError(
                f"{source}: planned with {key} = {planned} °C, above this machine's {here} °C"
            )
    problems = check_plan(plan.model_copy(update={"machine": machine}))
    if problems:
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        raise InputError(f"{source}: plan check failed: {problems[0]}{more}")
    return plan


def validate_plan_file(path: str | Path, machine: Machine) -> tuple[Plan, str]:
    """The plan at ``path`` and its text (kept by the journal), validated for ``machine``."""
    path = Path(path)
    try:
        size = path.stat().st_size
        if size > MAX_PLAN_BYTES:
            raise InputError(f"{path}: plan is larger than {MAX_PLAN_BYTES // 2**20} MB")
        text = path.read_text()
    except OSError as e:
        raise InputError(f"{path}: cannot read plan file ({e.strerror})") from e
    except UnicodeDecodeError as e:
        raise InputError(f"{path}: plan file is not UTF-8 text") from e
    return validate_plan_text(text, str(path), machine), text
