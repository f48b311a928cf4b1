"""The systemd unit keeps the daemon's files private and gives SIGTERM the time it needs."""

from __future__ import annotations

import configparser
from pathlib import Path

from laserfold.controller.executor import HOLD_SETTLE_S, MAX_STOP_DRAIN_S
from laserfold.planner.profiles import MarkerProfile

UNIT = Path(__file__).resolve().parents[1] / "packaging" / "laserfold.service"


def _service() -> configparser.SectionProxy:
    parser = configparser.ConfigParser(strict=False, interpolation=None)
    parser.optionxform = str  # type: ignore[assignment,method-assign]
    parser.read(UNIT)
    return parser["Service"]


def test_the_unit_makes_state_private() -> None:
    service = _service()
    assert service["UMask"] == "0077"
    assert service["StateDirectoryMode"] == "0700"
    assert service["RuntimeDirectoryMode"] == "0750"


def test_stop_timeout_covers_the_drain_the_daemon_allows() -> None:
    longest = MarkerProfile.model_fields["max_queued_laser_s"].metadata
    bound = next(m.le for m in longest if getattr(m, "le", None) is not None)
    # the blocks in flight finish, then hold and the journal: the unit must not kill it first
    assert MAX_STOP_DRAIN_S >= bound
    assert float(_service()["TimeoutStopSec"]) >= MAX_STOP_DRAIN_S + HOLD_SETTLE_S + 10
