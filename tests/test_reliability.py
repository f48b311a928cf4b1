"""Whole processes under faults: every simulator fault, a camera that stops, the guard, a
daemon killed with SIGKILL mid-job and resumed, hostile plans sending zero bytes.

The simulated marker's own execution log is the ground truth (see ``test_daemon.executions``).
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import time
from pathlib import Path

import pytest
from marker_support import MARKERS, identical_passes
from test_daemon import LASERFOLD, LENIENT_MACHINE, PLAN, DaemonProcess, executions, laser_ends_off

from laserfold.controller.journal import Journal
from laserfold.controller.lookahead import DEFAULT_LOOKAHEAD, MAX_LOOKAHEAD
from laserfold.planner.planfile import Plan
from laserfold.planner.profiles import Machine
from laserfold.sim_hw.execution_log import DeviceEvent, MotionSegment, read_log

BOUND_S = Machine().marker.max_queued_laser_s


def _run(
    tmp: Path,
    marker_options: str,
    camera: str = "none",
    *extra: str,
    plan: Plan = PLAN,
    kind: str = "sim",
) -> tuple[subprocess.CompletedProcess[str], Path]:
    path = tmp / "plan.json"
    path.write_text(plan.model_dump_json())
    if "--machine" not in extra:
        (tmp / "machine.toml").write_text(LENIENT_MACHINE)
        extra = (*extra, "--machine", str(tmp / "machine.toml"))
    log = tmp / "exec.jsonl"
    url = f"{kind}://?time_scale=20&log={log}" + (f"&{marker_options}" if marker_options else "")
    out = subprocess.run(
        [
            *LASERFOLD,
            "run",
            str(path),
            "--marker",
            url,
            "--camera",
            camera,
            "--state-dir",
            str(tmp / "state"),
            "--json",
            *extra,
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    return out, log


def _journal_matches_the_log(tmp: Path, log: Path, plan: Plan = PLAN) -> Journal:
    """Commands up to the checkpoint ran exactly once; after it, only blocks that were in
    flight (at most the lookahead's worth, journalled as uncertain) ran, each at most once
    (wholly or in part); nothing the journal never sent ran at all."""
    journal = Journal(tmp / "state" / "journal.sqlite3")
    (job,) = journal.jobs()
    counts = executions(log, plan)
    status = {e.index: e.status for e in journal.executed(job.id)}
    for index, count in counts.items():
        if index <= job.checkpoint:
            assert count == pytest.approx(1.0, abs=1e-3), (index, count)
        elif count > 0:
            # in flight at a fault (uncertain), or cut short by the guard's stop (partial)
            assert count <= 1.0 + 1e-3, (index, count)
            assert status.get(index) in ("sent", "partial"), (index, count, status.get(index))
            assert index <= job.checkpoint + 1 + MAX_LOOKAHEAD, (index, job.checkpoint)
    return journal


def _beam_off_within_bound(log: Path, since_event: str) -> None:
    """After the fault the beam was off within the driver's bound on queued laser time."""
    records = read_log(log)
    lit = [r for r in records if isinstance(r, MotionSegment) and r.power_w > 0]
    # the first such event once the job was under way (connecting resets the device too)
    fault_t = min(
        r.t
        for r in records
        if isinstance(r, DeviceEvent) and r.event == since_event and r.t > lit[0].t0
    )
    last_lit = max(r.t1 for r in lit)
    assert last_lit <= fault_t + BOUND_S + 0.05, (fault_t, last_lit)
    assert laser_ends_off(log)


FAULTS = [
    # option, what the device logs when it happens, words of the job's reason
    ("alarm_at=60", "alarm", "alarm"),
    ("error_at=60", "error", "refused"),
    ("reset_at=60", "reset", "reset"),
    ("drop_after=60", "line_dropped", "lost"),
    ("stall_after=60", "stalled", "answer"),
]


LMC_FAULTS = [
    ("usb_timeout_at=8", "usb_timeout", "did not answer"),
    ("unplug_at=8", "unplugged", "unplugged"),
    ("busy_stuck_at=8", "busy_stuck", "still busy"),
    ("status_garbage=0.05&status_garbage_after=8&seed=5", "status_garbage", "no lmc board sets"),
]
ALL_FAULTS = [("sim", *f) for f in FAULTS] + [("sim-lmc", *f) for f in LMC_FAULTS]


@pytest.mark.slow
@pytest.mark.parametrize(
    ("kind", "option", "event", "words"), ALL_FAULTS, ids=[f"{f[0]}-{f[1]}" for f in ALL_FAULTS]
)
def test_every_simulator_fault_stops_the_job_with_the_laser_off(
    tmp_path: Path, kind: str, option: str, event: str, words: str
) -> None:
    """GRBL's faults and the LMC board's: the job fails with a clear reason, and the beam is
    off within the bound on queued laser time of the fault, in the simulator's own log."""
    out, log = _run(tmp_path, option, kind=kind)
    assert out.returncode == 1, out.stderr
    result = json.loads(out.stdout)
    assert result["state"] == "failed" and words in result["reason"].lower(), result["reason"]
    _beam_off_within_bound(log, event)
    journal = _journal_matches_the_log(tmp_path, log)
    assert journal.jobs()[0].checkpoint < len(PLAN.commands) - 1


@pytest.mark.slow
def test_garbage_on_the_line_is_a_fault(tmp_path: Path) -> None:
    out, log = _run(tmp_path, "garbage=0.0002&seed=2")
    assert out.returncode == 1, out.stderr
    result = json.loads(out.stdout)
    assert result["state"] == "failed" and "unintelligible" in result["reason"], result
    assert result["executed"] < len(PLAN.commands)
    assert laser_ends_off(log)
    _journal_matches_the_log(tmp_path, log)


def _interrupted_by_a_camera_stop(
    tmp: Path, out: subprocess.CompletedProcess[str], log: Path
) -> Journal:
    """Assert the run ended as the guard ends a job whose camera stopped (interrupted, laser
    off, journal agreeing with the marker's log); the journal, for more checks."""
    assert out.returncode == 1, out.stderr
    result = json.loads(out.stdout)
    assert result["state"] == "interrupted"
    assert result["reason"].startswith("guard: camera stopped: no frame for"), result["reason"]
    assert laser_ends_off(log)
    return _journal_matches_the_log(tmp, log)


@pytest.mark.slow
@pytest.mark.parametrize("kind", MARKERS)
def test_camera_that_stops_trips_the_guard(tmp_path: Path, kind: str) -> None:
    out, log = _run(tmp_path, "", "sim://?stop_after=3", kind=kind)
    journal = _interrupted_by_a_camera_stop(tmp_path, out, log)
    states = [new for _, _, new, _ in journal.transitions(journal.jobs()[0].id)]
    assert states == ["queued", "running", "paused", "interrupted"]
    partial = {e.index for e in journal.executed(journal.jobs()[0].id) if e.status == "partial"}
    # the operator resumes it in the foreground, now without a camera: it completes, and the
    # only command not run exactly once is the one the stop cut short, run less than once
    # (not at all when the hold came during the travel that begins it: a started block is
    # never sent again), which the journal records as partial
    first_log = log.rename(tmp_path / "exec-first.jsonl")
    url = f"{kind}://?time_scale=20&log={log}"
    again = subprocess.run(
        [
            *LASERFOLD,
            "run",
            "--resume",
            "1",
            "--marker",
            url,
            "--camera",
            "none",
            "--state-dir",
            str(tmp_path / "state"),
            "--json",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert again.returncode == 0, again.stderr
    assert json.loads(again.stdout)["state"] == "completed"
    counts = executions([first_log, log])
    short = {i: c for i, c in counts.items() if c != pytest.approx(1.0, abs=1e-3)}
    assert len(short) <= 1 and all(c < 1 for c in short.values()), short
    if kind == "sim-lmc":  # tied by geometry: which of identical passes is short is arbitrary
        assert all(identical_passes(PLAN, i) & partial for i in short), (short, partial)
    else:
        assert set(short) <= partial, (short, partial)


@pytest.mark.slow
@pytest.mark.parametrize("kind", MARKERS)
def test_camera_that_freezes_trips_the_guard(tmp_path: Path, kind: str) -> None:
    """Repeating its last image is a camera that stopped: its frames keep nothing alive."""
    out, log = _run(tmp_path, "", "sim://?freeze_at=3&freeze_frames=100000", kind=kind)
    _interrupted_by_a_camera_stop(tmp_path, out, log)


@pytest.mark.slow
@pytest.mark.parametrize("kind", MARKERS)
def test_measured_over_the_hard_limit_holds_and_records_the_reason(
    tmp_path: Path, kind: str
) -> None:
    """A real plan keeps the twin at or below T_u = 100 °C, but the simulated sheet absorbs
    twice what the model assumes: the camera sees it over a 110 °C hard limit."""
    profile = tmp_path / "machine.toml"
    # reply_timeout_s as LENIENT_MACHINE's: only a hang, never a loaded host, fails the run
    profile.write_text(
        "t_limit_c = 110.0\n[guard]\nmargin_c = 500.0\n[marker]\nreply_timeout_s = 10.0\n"
    )
    planned = tmp_path / "cube.json"
    made = subprocess.run(
        [
            *LASERFOLD,
            "plan",
            "open-cube",
            "-o",
            str(planned),
            "--samples",
            "4",
            "--k",
            "4",
            "--grid",
            "30",
            "--machine",
            str(profile),
            "--json",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert made.returncode == 0, made.stderr
    plan = Plan.model_validate_json(planned.read_text())
    out, log = _run(
        tmp_path, "", "sim://?absorptivity_scale=2", "--machine", str(profile), plan=plan, kind=kind
    )
    assert out.returncode == 1, out.stderr
    result = json.loads(out.stdout)
    assert result["state"] == "interrupted"
    assert result["reason"].startswith("guard: measured sheet maximum"), result["reason"]
    assert "over the hard limit 110.0 °C" in result["reason"]
    assert result["measured_peak_c"] > 110.0 > result["predicted_peak_c"]
    assert laser_ends_off(log)
    _journal_matches_the_log(tmp_path, log, plan)


@pytest.mark.slow
def test_hostile_plans_send_zero_bytes(tmp_path: Path) -> None:
    """Refused plans never open the marker: a real pty stands in for it and receives nothing."""
    master, slave = os.openpty()
    port = os.ttyname(slave)
    good = json.loads(PLAN.model_dump_json())
    bad_plans = {
        "truncated.json": PLAN.model_dump_json()[:500],
        "version.json": json.dumps({**good, "format": "laserfold.plan/0"}),
        "nan.json": PLAN.model_dump_json().replace('"power_w":8.0', '"power_w":NaN', 1),
        "range.json": json.dumps(
            {
                **good,
                "commands": [{**good["commands"][0], "segment": [[1e6, 0], [1e6, 1]]}]
                + good["commands"][1:],
            }
        ),
    }
    for name, text in bad_plans.items():
        path = tmp_path / name
        path.write_text(text)
        out = subprocess.run(
            [
                *LASERFOLD,
                "run",
                str(path),
                "--marker",
                port,
                "--camera",
                "none",
                "--state-dir",
                str(tmp_path / "state"),
            ],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert out.returncode == 2, (name, out.stderr)
        assert out.stderr.startswith("laserfold: ") and out.stderr.count("\n") == 1, out.stderr
    os.set_blocking(master, False)
    with pytest.raises(BlockingIOError):
        os.read(master, 1024)
    os.close(master)
    os.close(slave)


def _wait_until_the_log_settles(log: Path, quiet_s: float = 0.5, bound_s: float = 60.0) -> None:
    """Until the simulator (still running, as a real controller would) has written nothing for
    ``quiet_s``: what it logs for the daemon's last words comes on its own time, which a fixed
    0.2 s did not always leave it on a loaded host. ``bound_s`` only bounds a hang."""
    deadline = time.monotonic() + bound_s
    size, since = log.stat().st_size, time.monotonic()
    while time.monotonic() - since < quiet_s:
        assert time.monotonic() < deadline, f"{log} still growing after {bound_s} s"
        time.sleep(0.05)
        now = log.stat().st_size
        if now != size:
            size, since = now, time.monotonic()


@pytest.mark.slow
@pytest.mark.timeout(900)
@pytest.mark.parametrize(
    ("kind", "lookahead"), [("grbl", 0), ("grbl", DEFAULT_LOOKAHEAD), ("lmc", DEFAULT_LOOKAHEAD)]
)
def test_kill_9_mid_job_then_resume_executes_every_command_exactly_once(
    tmp_path: Path, kind: str, lookahead: int
) -> None:
    """The firmware outlives the host (a separate process, like a real controller): it drains
    what it received while the daemon is dead, and the resumed job must neither repeat nor
    skip anything, with one block in flight and with the lookahead's several."""
    log = tmp_path / "exec.jsonl"
    device = subprocess.Popen(
        [*LASERFOLD, "simhw", "--kind", kind, "--options", f"time_scale=4&log={log}", "--json"],
        stdout=subprocess.PIPE,
        text=True,
    )
    daemon: DaemonProcess | None = None
    try:
        assert device.stdout is not None
        served = json.loads(device.stdout.readline())
        port = served["port"] if kind == "grbl" else served["url"]
        daemon = DaemonProcess(tmp_path, port)
        with daemon.config.open("a") as config:
            config.write(f"lookahead = {lookahead}\n")
        daemon.start()
        job = daemon.call("submit", plan=PLAN.model_dump_json(), name="plan.json")
        for kill_at in (25, 70):
            daemon.wait_done(job["id"], kill_at, timeout_s=300)
            daemon.stop(signal.SIGKILL)
            daemon.start()
            info = daemon.call("status", job=job["id"])["job"]
            assert info["state"] == "interrupted" and info["reason"] == "found running at start-up"
            assert daemon.call("resume", job=job["id"])["state"] == "queued"
        daemon.wait_state(job["id"], {"completed"}, timeout_s=300)
        daemon.stop()
        _wait_until_the_log_settles(log)
        counts = executions(log)
        assert all(c == pytest.approx(1.0, abs=1e-3) for c in counts.values()), {
            i: c for i, c in counts.items() if c != pytest.approx(1.0, abs=1e-3)
        }
        assert laser_ends_off(log)
    finally:
        if daemon is not None and daemon.proc is not None and daemon.proc.poll() is None:
            daemon.stop(signal.SIGKILL)
        device.send_signal(signal.SIGINT)
        try:
            device.wait(10)
        except subprocess.TimeoutExpired:
            device.kill()


@pytest.mark.slow
@pytest.mark.parametrize("kind", MARKERS)
def test_dry_run_moves_everything_with_the_beam_off(tmp_path: Path, kind: str) -> None:
    out, log = _run(tmp_path, "", "none", "--dry-run", kind=kind)
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout)
    assert result["dry_run"] and result["reason"] == "all commands executed (dry run)"
    records = read_log(log)
    assert not [r for r in records if isinstance(r, MotionSegment) and r.power_w > 0]
    # every pass's end was reached (G-code has 3 decimals, galvo units are 1.7 µm)
    ends = [(r.x1, r.y1) for r in records if isinstance(r, MotionSegment)]
    assert all(
        any(math.dist(end, c.segment[1]) <= 0.001 for end in ends)
        for c in PLAN.commands
        if c.op != "delay"
    )
    (job,) = Journal(tmp_path / "state" / "journal.sqlite3").jobs()
    assert job.dry_run and job.checkpoint == len(PLAN.commands) - 1
