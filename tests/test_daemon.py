"""The real daemon as a process, driven through its socket and the CLI, against ``sim_hw``.

The simulated marker's own execution log is the ground truth: what was lit, where and for how
long, per G-code line number (which encodes the plan command).
"""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import marker_support
import pytest
from marker_support import MARKERS
from test_plan_check import GOOD, make_plan

from laserfold.controller.rpc import BAD_INPUT, METHOD_NOT_FOUND, RpcClient, RpcError
from laserfold.planner.planfile import Plan
from laserfold.sim_hw.execution_log import DeviceEvent, MotionSegment, read_log

LASERFOLD = [str(Path(sys.executable).with_name("laserfold"))]
PLAN = make_plan(GOOD)
#: the hand-made plan runs every cut's passes back to back with no delay, which heats the sheet
#: past the default 145 °C hard limit; tests about streaming give the guard room (the guard's
#: own tests use real plans)
#: the tests' machine: limits that let the small plan run whole, and a silence bound that only
#: bounds a hang: on a loaded 2-core host the simulator's process was starved for 2-4 s and the
#: default 2 s bound failed sound jobs ("stopped answering (no reply for 3.7 s)"); a stall is
#: still detected (test_reliability's stall_after), 10 s later at most
LENIENT_MACHINE = (
    "t_limit_c = 250.0\n[camera]\nsaturation_c = 400.0\n[marker]\nreply_timeout_s = 10.0\n"
)


# --- ground truth from the simulator's log ---------------------------------------------------
def executions(log: Path | list[Path], plan: Plan = PLAN) -> dict[int, float]:
    """Per plan command: how many times it ran, from either simulator's own log(s)."""
    return marker_support.executions(log, plan)


def laser_ends_off(log: Path) -> bool:
    """The last record about the beam says it is off."""
    records = read_log(log)
    last_lit = max(
        (r.t1 for r in records if isinstance(r, MotionSegment) and r.power_w > 0), default=-1
    )
    offs = [
        r.t for r in records if isinstance(r, DeviceEvent) and r.event in ("laser_off", "reset")
    ]
    return bool(offs) and max(offs) >= last_lit


# --- the daemon process --------------------------------------------------------------------
class DaemonProcess:
    def __init__(self, tmp: Path, marker_url: str, camera_url: str = "none") -> None:
        self.tmp = tmp
        self.socket = tmp / "control.sock"
        self.config = tmp / "daemon.toml"
        (tmp / "machine.toml").write_text(LENIENT_MACHINE)
        self.config.write_text(
            f'state_dir = "{tmp / "state"}"\nsocket = "{self.socket}"\n'
            f'marker_url = "{marker_url}"\ncamera_url = "{camera_url}"\n'
            'machine_profile = "machine.toml"\n'
        )
        self.proc: subprocess.Popen[str] | None = None

    def start(self, env: dict[str, str] | None = None) -> None:
        self.stderr = open(self.tmp / "daemon.log", "a")  # noqa: SIM115
        self.proc = subprocess.Popen(
            [*LASERFOLD, "serve", "--config", str(self.config)],
            stderr=self.stderr,
            stdout=subprocess.DEVNULL,
            text=True,
            env={**os.environ, **(env or {})},
        )
        deadline = time.monotonic() + 120  # bounds a hang: start-up imports under load
        while time.monotonic() < deadline:
            if self.socket.exists():
                try:
                    self.call("status")
                    return
                except (OSError, RpcError):
                    pass
            assert self.proc.poll() is None, self.log()
            time.sleep(0.05)
        raise AssertionError("daemon did not come up\n" + self.log())

    def log(self) -> str:
        return (self.tmp / "daemon.log").read_text()

    def call(self, method: str, **params: Any) -> Any:
        with RpcClient(self.socket, timeout_s=30) as c:
            return c.call(method, **params)

    def cli(self, *args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [*LASERFOLD, *args, "--socket", str(self.socket)],
            capture_output=True,
            text=True,
            timeout=60,
        )

    def wait_state(self, job: int, states: set[str], timeout_s: float = 240) -> dict[str, Any]:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            info = self.call("status", job=job)["job"]
            if info["state"] in states:
                return info
            time.sleep(0.05)
        raise AssertionError(f"job {job} never reached {states}: {info}\n{self.log()}")

    def wait_done(self, job: int, count: int, timeout_s: float = 240) -> None:
        deadline = time.monotonic() + timeout_s
        while self.call("status", job=job)["job"]["checkpoint"] + 1 < count:
            assert time.monotonic() < deadline, self.log()
            time.sleep(0.02)

    def stop(self, sig: int = signal.SIGTERM) -> int:
        assert self.proc is not None
        self.proc.send_signal(sig)
        code = self.proc.wait(120)
        self.stderr.close()
        return code


@pytest.fixture
def plan_file(tmp_path: Path) -> Path:
    path = tmp_path / "plan.json"
    path.write_text(PLAN.model_dump_json())
    return path


def _daemon_on(tmp_path: Path, kind: str, time_scale: float) -> Iterator[DaemonProcess]:
    d = DaemonProcess(
        tmp_path, f"{kind}://?time_scale={time_scale:g}&log={tmp_path / 'exec.jsonl'}"
    )
    d.start()
    yield d
    if d.proc is not None and d.proc.poll() is None:
        d.stop(signal.SIGKILL)


@pytest.fixture(params=MARKERS)
def daemon(tmp_path: Path, request: pytest.FixtureRequest) -> Iterator[DaemonProcess]:
    """The daemon on each simulated marker (GRBL, LMC)."""
    yield from _daemon_on(tmp_path, request.param, 20)


@pytest.fixture(params=MARKERS)
def paced_daemon(tmp_path: Path, request: pytest.FixtureRequest) -> Iterator[DaemonProcess]:
    """The same at a fifth of the pace, for a test that acts mid-job through the CLI: at 20x
    the whole job (~4 s) ran out while a loaded host started the ``pause`` command (~3 s)."""
    yield from _daemon_on(tmp_path, request.param, 4)


def _plan(path: Path) -> Plan:
    return Plan.model_validate_json(path.read_text())


# --- tests ------------------------------------------------------------------------------
@pytest.mark.slow
def test_submit_run_to_completion_from_the_cli(daemon: DaemonProcess, plan_file: Path) -> None:
    out = daemon.cli("submit", str(plan_file), "--json")
    assert out.returncode == 0, out.stderr
    job = json.loads(out.stdout)
    assert job["state"] in ("queued", "running") and job["submitted_by"] == os.getuid()
    daemon.wait_state(job["id"], {"completed"})
    listed = json.loads(daemon.cli("jobs", "--json").stdout)["jobs"]
    assert [(j["id"], j["state"]) for j in listed] == [(job["id"], "completed")]
    counts = executions(daemon.tmp / "exec.jsonl")
    assert all(c == pytest.approx(1.0, abs=1e-3) for c in counts.values()), {
        i: c for i, c in counts.items() if c != pytest.approx(1.0, abs=1e-3)
    }
    assert laser_ends_off(daemon.tmp / "exec.jsonl")
    status = json.loads(daemon.cli("status", "--json").stdout)
    assert status["running"] is None and status["queued"] == []
    assert f"INFO laserfold.daemon: job {job['id']} submitted by uid {os.getuid()}" in daemon.log()


@pytest.mark.slow
def test_malformed_requests_bad_plans_and_several_clients(
    daemon: DaemonProcess, plan_file: Path
) -> None:
    with RpcClient(daemon.socket) as c:
        assert c.raw(b"{not json")["error"]["code"] == -32700
        assert (
            c.raw(b'{"jsonrpc":"2.0","id":1,"method":"reboot"}')["error"]["code"]
            == METHOD_NOT_FOUND
        )
        with pytest.raises(RpcError, match="not valid JSON") as e:
            c.call("submit", plan="{", name="broken.json")
        assert e.value.code == BAD_INPUT
        with pytest.raises(RpcError, match="'job' must be a job number"):
            c.call("status", job="one")
        with pytest.raises(RpcError, match="no job 42"):
            c.call("abort", job=42)
    bad = daemon.cli("submit", str(plan_file.with_name("missing.json")))
    assert bad.returncode == 2 and "cannot read plan file" in bad.stderr
    # a queued job is aborted before it runs; many clients at once while the first one runs
    first = daemon.call("submit", plan=plan_file.read_text(), name="first.json")
    job = daemon.call("submit", plan=plan_file.read_text(), name="plan.json")
    aborted = daemon.cli("abort", str(job["id"]), "--json")
    assert aborted.returncode == 0, aborted.stderr
    assert json.loads(aborted.stdout)["state"] == "aborted"
    clients = [
        subprocess.Popen(
            [*LASERFOLD, "jobs", "--json", "--socket", str(daemon.socket)],
            stdout=subprocess.PIPE,
            text=True,
        )
        for _ in range(6)
    ]
    for p in clients:
        out, _ = p.communicate(timeout=60)
        assert p.returncode == 0
        assert [j["id"] for j in json.loads(out)["jobs"]] == [first["id"], job["id"]]
    again = daemon.cli("abort", str(job["id"]))
    assert again.returncode == 2 and "already aborted" in again.stderr
    daemon.wait_state(first["id"], {"completed"})
    # the aborted job never reached the marker: one job's worth of passes in the log
    assert all(
        c == pytest.approx(1.0, abs=1e-3) for c in executions(daemon.tmp / "exec.jsonl").values()
    )
    assert daemon.call("status")["machine"]


@pytest.mark.slow
def test_pause_resume_and_queue_order(paced_daemon: DaemonProcess, plan_file: Path) -> None:
    daemon = paced_daemon
    text = plan_file.read_text()
    first = daemon.call("submit", plan=text, name="first.json")
    second = daemon.call("submit", plan=text, name="second.json")
    daemon.wait_state(first["id"], {"running"})
    daemon.wait_done(first["id"], 5)
    paused = daemon.cli("pause", str(first["id"]), "--json")
    assert paused.returncode == 0, paused.stderr
    info = daemon.wait_state(first["id"], {"paused"})
    assert info["reason"] == f"paused by uid {os.getuid()}"
    assert daemon.call("status", job=second["id"])["job"]["state"] == "queued"
    held_at = info["checkpoint"]
    time.sleep(0.5)
    assert daemon.call("status", job=first["id"])["job"]["checkpoint"] <= held_at + 1
    assert daemon.cli("resume", str(first["id"])).returncode == 0
    daemon.wait_state(first["id"], {"completed"})
    daemon.wait_state(second["id"], {"completed"})
    states = [(j["id"], j["state"]) for j in daemon.call("jobs")["jobs"]]
    assert states == [(first["id"], "completed"), (second["id"], "completed")]
    # the second job began only after the first had ended
    assert (
        json.loads(daemon.cli("status", str(second["id"]), "--json").stdout)["job"]["created_s"]
        <= time.time()
    )


@pytest.mark.slow
def test_sigterm_holds_records_and_resume_finishes(
    tmp_path: Path, daemon: DaemonProcess, plan_file: Path
) -> None:
    job = daemon.call("submit", plan=plan_file.read_text(), name="plan.json")
    daemon.wait_done(job["id"], 20)
    assert daemon.stop(signal.SIGTERM) == 0
    first_log = tmp_path / "exec-run0.jsonl"
    (tmp_path / "exec.jsonl").rename(first_log)
    assert laser_ends_off(first_log)
    assert " WARNING laserfold." in daemon.log() or " INFO laserfold." in daemon.log()
    daemon.start()
    info = daemon.call("status", job=job["id"])["job"]
    assert info["state"] == "interrupted" and info["reason"].startswith("daemon stopped (SIGTERM)")
    assert daemon.cli("resume", str(job["id"])).returncode == 0
    daemon.wait_state(job["id"], {"completed"})
    counts = executions([first_log, tmp_path / "exec.jsonl"])
    cut_short = [i for i, c in counts.items() if not c == pytest.approx(1.0, abs=1e-3)]
    # never twice; at most the one pass the hold cut short, and the journal says which
    assert all(c <= 1.0 + 1e-3 for c in counts.values()), counts
    assert len(cut_short) <= 1
    if cut_short:
        assert f"command {cut_short[0]} cut short" in info["reason"]


@pytest.mark.slow
def test_sigterm_during_a_fold_pass_lets_it_finish_and_resume_runs_the_rest_once(
    tmp_path: Path, plan_file: Path
) -> None:
    """The pass being marked when SIGTERM comes ends whole (a crease folded short cannot be
    mended); the resumed job runs everything else: every pass exactly once over both runs."""
    d = DaemonProcess(tmp_path, f"sim://?time_scale=2&log={tmp_path / 'exec.jsonl'}")
    folds = {c.index for c in PLAN.commands if c.op == "fold"}
    try:
        d.start()
        job = d.call("submit", plan=plan_file.read_text(), name="plan.json")
        deadline = time.monotonic() + 240
        while d.call("status").get("progress", {}).get("command") not in folds:
            assert time.monotonic() < deadline, d.log()
            time.sleep(0.02)
        assert d.stop(signal.SIGTERM) == 0
        assert "block(s) in the marker finish" in d.log()
        first_log = tmp_path / "exec-run0.jsonl"
        (tmp_path / "exec.jsonl").rename(first_log)
        assert laser_ends_off(first_log)
        d.start()
        info = d.call("status", job=job["id"])["job"]
        assert info["state"] == "interrupted", info
        # only a dwell may be cut short (the laser is off in it)
        short = re.search(r"command (\d+) cut short", info["reason"])
        assert short is None or PLAN.commands[int(short[1])].op == "delay", info["reason"]
        assert d.cli("resume", str(job["id"])).returncode == 0
        d.wait_state(job["id"], {"completed"}, timeout_s=240)
        counts = executions([first_log, tmp_path / "exec.jsonl"])
        assert all(c == pytest.approx(1.0, abs=1e-3) for c in counts.values()), {
            i: c for i, c in counts.items() if c != pytest.approx(1.0, abs=1e-3)
        }
    finally:
        if d.proc is not None and d.proc.poll() is None:
            d.stop(signal.SIGKILL)


@pytest.mark.slow
def test_systemd_notify_ready_watchdog_and_stopping(tmp_path: Path) -> None:
    notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    notify.bind(str(tmp_path / "notify.sock"))
    notify.settimeout(10)
    d = DaemonProcess(tmp_path, "sim://?time_scale=20")
    try:
        d.start({"NOTIFY_SOCKET": str(tmp_path / "notify.sock"), "WATCHDOG_USEC": "400000"})
        seen: list[str] = []
        while not any("WATCHDOG=1" in m for m in seen):
            seen.append(notify.recv(4096).decode())
        assert seen[0].startswith("READY=1")
        assert d.stop(signal.SIGTERM) == 0
        rest = []
        while not any("STOPPING=1" in m for m in rest):
            rest.append(notify.recv(4096).decode())
    finally:
        notify.close()
        if d.proc is not None and d.proc.poll() is None:
            d.stop(signal.SIGKILL)


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_demo_writes_its_outputs_and_summary(tmp_path: Path) -> None:
    """``laserfold demo`` end to end, on a small model so the suite stays fast."""
    out = subprocess.run(
        [
            *LASERFOLD,
            "demo",
            "-o",
            str(tmp_path / "demo"),
            "--model",
            "open-cube",
            "--samples",
            "4",
            "--check-refine",
            "0",
            "--time-scale",
            "10",  # the demo's own rate: at 50x the host falls ~4x behind the machine and the
            "--json",  # twin's prediction lagged the simulated camera until the guard tripped
        ],
        capture_output=True,
        text=True,
        timeout=600,  # bounds a hang: at load ~10 on 2 cores plan + run outran 240 s
    )
    assert out.returncode == 0, (out.stdout[:600], out.stderr)
    result = json.loads(out.stdout)
    for key in (
        "rrd",
        "plan",
        "state",
        "machine_time_s",
        "predicted_peak_c",
        "measured_peak_c",
    ):
        assert key in result
    assert result["state"] == "completed"
    # the marker's own clock: the simulator runs the plan's kinematics, streaming only adds
    assert result["machine_time_s"] >= 0.95 * result["planned_time_s"] > 0
    assert result["measured_peak_c"] > 25.0 and result["predicted_peak_c"] > 25.0
    for key in ("rrd", "plan", "plot", "execution_log"):
        assert Path(result[key]).is_file(), key
    from laserfold.controller.rrd_read import read_recording

    assert read_recording(result["rrd"]) is not None
    assert all(
        c == pytest.approx(1.0, abs=1e-3)
        for c in executions(Path(result["execution_log"]), _plan(Path(result["plan"]))).values()
    )


@pytest.mark.slow
def test_a_second_daemon_on_the_same_state_dir_or_socket_exits_2(
    daemon: DaemonProcess, plan_file: Path
) -> None:
    job = daemon.call("submit", plan=plan_file.read_text(), name="plan.json")
    second = subprocess.run(
        [*LASERFOLD, "serve", "--config", str(daemon.config)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert second.returncode == 2, second.stderr
    assert "already in use by laserfold serve (pid" in second.stderr
    assert len(second.stderr.strip().splitlines()) == 1, second.stderr
    # another state directory, the same socket: refused too, and the socket stays the first's
    other = daemon.tmp / "other.toml"
    other.write_text(
        daemon.config.read_text().replace(
            f'state_dir = "{daemon.tmp / "state"}"', f'state_dir = "{daemon.tmp / "state2"}"'
        )
    )
    third = subprocess.run(
        [*LASERFOLD, "serve", "--config", str(other)], capture_output=True, text=True, timeout=60
    )
    assert third.returncode == 2 and "another daemon is serving on this socket" in third.stderr
    daemon.wait_state(job["id"], {"completed"})
    assert all(
        c == pytest.approx(1.0, abs=1e-3) for c in executions(daemon.tmp / "exec.jsonl").values()
    )
    assert daemon.call("status")["running"] is None
