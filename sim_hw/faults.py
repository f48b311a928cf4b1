"""Options of a simulated marker, read from the query of its ``sim://`` URL.

Faults are named after what a user would see and are deterministic, so a test can say "the
line drops after 40 lines" and get exactly that. Line counts are 1-based and count the G-code
lines the device receives (``$`` system commands, as sent while connecting, do not count), so
they mean the same whatever the driver does to set up.

=============== ================================================================================
option          meaning
=============== ================================================================================
time_scale      machine seconds per wall second (default 1; 20 runs a job 20× faster)
baud            emulated line rate in bits per machine second, 10 bits a byte (default 115200)
log             write the execution log (JSON lines) to this path
drop_after=N    the line goes dead after the N-th G-code line (a USB cable pulled)
stall_after=N   after the N-th line the firmware stops reading and answering (a hung link);
                motion already queued keeps running, as on a real controller
error_at=N      answer line N with ``error:20`` instead of executing it
alarm_at=N      line N triggers ``ALARM:1`` (hard limit): motion stops at once, reset needed
reset_at=N      the controller reboots on line N: motion stops, banner mid-job
garbage=P       each byte the device sends is replaced by a random byte with probability P
garbage_after=N the noise starts after the N-th G-code line (default 0: from power-up)
seed            seed of the garbage generator (default 0)
laser_mode      ``$32`` at power-up (default 1; 0 makes the driver refuse the device)
start_alarm     1: power up in the alarm state, as GRBL does with homing enabled
factory         1: power up with GRBL 1.1h's factory motion settings (``$110``-``$112`` 500
                mm/min, ``$120``-``$122`` 10 mm/s²), a controller never set up for the machine
=============== ================================================================================
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from urllib.parse import urlsplit

from laserfold.hw.url_options import OptionKind, parse_options
from laserfold.planner.errors import InputError


@dataclass(frozen=True)
class SimOptions:
    time_scale: float = 1.0
    baud: int = 115200
    log: str | None = None
    drop_after: int | None = None
    stall_after: int | None = None
    error_at: int | None = None
    alarm_at: int | None = None
    reset_at: int | None = None
    garbage: float = 0.0
    garbage_after: int = 0
    seed: int = 0
    laser_mode: int = 1
    start_alarm: int = 0
    factory: int = 0


_LINE_FAULTS = ("drop_after", "stall_after", "error_at", "alarm_at", "reset_at")


def parse_query(query: str) -> SimOptions:
    """The options in a URL query string such as ``time_scale=20&alarm_at=40``."""
    kinds: dict[str, OptionKind] = {
        f.name: str if f.name == "log" else float if f.name in ("time_scale", "garbage") else int
        for f in fields(SimOptions)
    }
    values = parse_options(query, kinds, family="sim")
    options = SimOptions(**values)  # type: ignore[arg-type]
    if not options.time_scale > 0:
        raise InputError(f"sim option time_scale must be > 0, got {options.time_scale}")
    if not 1200 <= options.baud <= 4_000_000:
        raise InputError(f"sim option baud must be within 1200..4000000, got {options.baud}")
    if not 0.0 <= options.garbage <= 1.0:
        raise InputError(f"sim option garbage is a probability within 0..1, got {options.garbage}")
    if options.garbage_after < 0:
        raise InputError(f"sim option garbage_after counts lines, got {options.garbage_after}")
    for name in _LINE_FAULTS:
        n = getattr(options, name)
        if n is not None and n < 1:
            raise InputError(f"sim option {name} counts lines from 1, got {n}")
    for name in ("laser_mode", "start_alarm", "factory"):
        if getattr(options, name) not in (0, 1):
            raise InputError(f"sim option {name} must be 0 or 1")
    return options


def parse_sim_url(url: str) -> SimOptions:
    """The options of ``sim://?…``; anything else after ``sim://`` is an error naming it."""
    parts = urlsplit(url)
    if parts.scheme != "sim":
        raise InputError(f"not a sim:// URL: {url!r}")
    if parts.netloc or parts.path not in ("", "/") or parts.fragment:
        raise InputError(f"malformed sim URL {url!r}: options go in the query, sim://?name=value&…")
    return parse_query(parts.query)
