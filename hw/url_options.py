"""The ``name=value&…`` options of a device URL (``sim://?…``, ``sim-lmc://?…``, a camera's).

A device is chosen by URL (pyserial's ``serial_for_url`` habit) and a simulator's faults are
switched on in its query. Every such query is read by the same rules, so that a typo is never
silently a default: each name is known and given once, a number is finite and of its kind, a
path is not empty. Range checks that depend on the option stay with the device that has it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from urllib.parse import parse_qsl

from laserfold.planner.errors import InputError

#: what an option holds: ``int`` or ``float`` (finite numbers) or ``str`` (a path, not empty)
OptionKind = type[int] | type[float] | type[str]


def parse_options(
    query: str, kinds: Mapping[str, OptionKind], *, family: str, context: str = ""
) -> dict[str, int | float | str]:
    """The options in ``query``, converted to their kind; :class:`InputError` names the problem.

    ``family`` names the options in messages ("sim", "sim-lmc", "camera"); ``context`` goes
    before each message (e.g. the URL it came from).
    """
    try:
        pairs = parse_qsl(query, keep_blank_values=True, strict_parsing=bool(query))
    except ValueError:
        raise InputError(
            f"{context}malformed query {query!r} of {family} options (expected name=value&…)"
        ) from None
    values: dict[str, int | float | str] = {}
    for name, text in pairs:
        kind = kinds.get(name)
        if kind is None:
            raise InputError(
                f"{context}unknown {family} option {name!r} (known: {', '.join(sorted(kinds))})"
            )
        if name in values:
            raise InputError(f"{context}{family} option {name!r} given twice")
        if kind is str:
            if not text:
                raise InputError(f"{context}{family} option {name} needs a path")
            values[name] = text
            continue
        try:
            number: float = float(text) if kind is float else int(text)
        except ValueError:
            what = "an integer" if kind is int else "a number"
            raise InputError(f"{context}{family} option {name}={text!r} is not {what}") from None
        if not math.isfinite(number):
            raise InputError(f"{context}{family} option {name}={text!r} is not a finite number")
        values[name] = number
    return values
