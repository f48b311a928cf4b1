"""The daemon's TOML configuration: strict keys, paths relative to the file, device overrides."""

from __future__ import annotations

from pathlib import Path

import pytest

from laserfold.controller.config import DaemonConfig, load_config
from laserfold.planner.errors import InputError


def test_defaults_and_relative_paths(tmp_path: Path) -> None:
    assert load_config(None) == DaemonConfig()
    (tmp_path / "machine.toml").write_text('name = "bench"\nt_limit_c = 140.0\n')
    path = tmp_path / "daemon.toml"
    path.write_text(
        'state_dir = "state"\nsocket = "run/control.sock"\nmachine_profile = "machine.toml"\n'
        'marker_url = "/dev/ttyUSB0"\ncamera_url = "none"\nlookahead = 1\n'
    )
    config = load_config(path)
    assert config.state_dir == tmp_path / "state" and config.socket == tmp_path / "run/control.sock"
    assert config.journal_path == tmp_path / "state" / "journal.sqlite3"
    machine = config.machine()
    assert machine.name == "bench" and machine.t_limit_c == 140.0
    assert machine.marker.url == "/dev/ttyUSB0" and machine.camera.url == "none"


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ("sockets = 'x'\n", "sockets: Extra inputs are not permitted"),
        ("twin_hz = 0\n", "twin_hz"),
        ("lookahead = 15\n", "lookahead"),
        ("state_dir = [\n", "not valid TOML"),
    ],
)
def test_bad_configs_are_one_line_errors(tmp_path: Path, text: str, words: str) -> None:
    path = tmp_path / "daemon.toml"
    path.write_text(text)
    with pytest.raises(InputError, match=words) as e:
        load_config(path)
    assert str(e.value).startswith(str(path)) and "\n" not in str(e.value)


def test_missing_file_and_unknown_group(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="cannot read"):
        load_config(tmp_path / "nope.toml")
    with pytest.raises(InputError, match="no group named"):
        DaemonConfig(socket_group="no-such-group-laserfold").socket_gid()
