"""The daemon's TOML configuration, validated as strictly as the profiles.

Everything the daemon needs to run unattended: which marker and camera, which machine profile
(the real machine's limits, against which every submitted plan is validated), where its state
lives and who may talk to it. Unknown keys and out-of-range values are errors naming the key.

Example (``/etc/laserfold/daemon.toml``)::

    state_dir = "/var/lib/laserfold"
    socket = "/run/laserfold/control.sock"
    socket_group = "laserfold"
    marker_url = "/dev/ttyUSB0"
    camera_url = "v4l2:/dev/video0"
    machine_profile = "/etc/laserfold/machine.toml"
    live_port = 9090        # optional: rerun's web viewer on 127.0.0.1:9090, its data on 9091
"""

from __future__ import annotations

import grp
from pathlib import Path
from typing import Annotated

from pydantic import Field

from laserfold.planner.errors import InputError
from laserfold.planner.profiles import Machine, _load_toml, load_machine
from laserfold.planner.schema import StrictModel

from .lookahead import DEFAULT_LOOKAHEAD, MAX_LOOKAHEAD


class DaemonConfig(StrictModel):
    #: journal, recordings and the copy of every plan
    state_dir: Path = Path("/var/lib/laserfold")
    #: the control socket (created with mode 0660)
    socket: Path = Path("/run/laserfold/control.sock")
    #: group that owns the socket, so its members may submit jobs; None keeps the daemon's group
    socket_group: str | None = None
    #: overrides the machine profile's marker and camera URLs when set
    marker_url: str | None = None
    camera_url: str | None = None
    #: the machine profile TOML; None = the built-in default machine
    machine_profile: Path | None = None
    #: how often the twin advances and the guard looks at the sheet while a job runs (Hz)
    twin_hz: Annotated[float, Field(gt=0, le=100, allow_inf_nan=False)] = 10.0
    #: write a recording (.rrd) of every job into ``<state_dir>/runs``
    record: bool = True
    #: blocks handed to the marker beyond the one executing (see controller.lookahead): more
    #: keeps the marker busy instead of idle for a status round trip between blocks; after a
    #: crash the blocks' signature positions tell how many of them ran (the kill -9 test
    #: proves 0 and the default); 0 keeps the uncertainty to one block
    lookahead: Annotated[int, Field(ge=0, le=MAX_LOOKAHEAD)] = DEFAULT_LOOKAHEAD
    #: serve the live web viewer on 127.0.0.1 at this port (its gRPC proxy on the next one),
    #: started once with the daemon so a browser tab stays valid from job to job
    #: (controller.live_view); every job then streams its recording there. None = off
    live_port: Annotated[int, Field(ge=1, le=65534, strict=True)] | None = None

    @property
    def journal_path(self) -> Path:
        return self.state_dir / "journal.sqlite3"

    @property
    def runs_dir(self) -> Path:
        return self.state_dir / "runs"

    def machine(self) -> Machine:
        """The machine profile with this config's device URLs applied."""
        machine = load_machine(self.machine_profile)
        if self.marker_url is not None:
            machine = machine.model_copy(
                update={"marker": machine.marker.model_copy(update={"url": self.marker_url})}
            )
        if self.camera_url is not None:
            machine = machine.model_copy(
                update={"camera": machine.camera.model_copy(update={"url": self.camera_url})}
            )
        return machine

    def socket_gid(self) -> int | None:
        if self.socket_group is None:
            return None
        try:
            return grp.getgrnam(self.socket_group).gr_gid
        except KeyError as e:
            raise InputError(f"socket_group: no group named {self.socket_group!r}") from e


def load_config(path: str | Path | None) -> DaemonConfig:
    """The configuration at ``path``, or the defaults when ``path`` is None."""
    if path is None:
        return DaemonConfig()
    path = Path(path)
    # the profiles' strict TOML loader: the same one-line errors naming the key
    config: DaemonConfig = _load_toml(path, DaemonConfig, "daemon config")  # type: ignore[assignment]
    base = path.parent
    # relative paths in the file are relative to the file, not to the daemon's working directory
    return config.model_copy(
        update={
            "state_dir": base / config.state_dir,
            "socket": base / config.socket,
            "machine_profile": None
            if config.machine_profile is None
            else base / config.machine_profile,
        }
    )
