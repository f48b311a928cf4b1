"""Live view: the real ``rerun`` proxy and web viewer, on loopback only, fed by a real RunLog.

What arrives is checked two ways: a second ``rerun`` process reads the proxy and saves what it
gets to an ``.rrd`` that our reader must find complete; and a gRPC-web request exactly as the
browser's web viewer makes it (its page's Origin, the proxy's ReadMessages) gets the stream.
"""

from __future__ import annotations

import http.client
import ipaddress
import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest
import rerun as rr
from runlog_support import bump, two_face_plan
from test_daemon import LENIENT_MACHINE, DaemonProcess
from test_plan_check import GOOD, make_plan

from laserfold.controller.live_view import (
    HOST,
    LiveView,
    check_port_free,
    rerun_env,
    rerun_executable,
)
from laserfold.controller.rrd_read import Recording, read_recording
from laserfold.controller.runlog import RunLog
from laserfold.planner.errors import InputError
from laserfold.planner.planfile import Plan, save_plan

LASERFOLD = str(Path(sys.executable).with_name("laserfold"))
READ_MESSAGES = "/rerun.sdk_comms.v1alpha1.MessageProxyService/ReadMessages"
#: close() of a RunLog whose proxy died must return within this (s); measured ≈ 1-10 ms
CLOSE_BOUND_S = 2.0


# --- helpers --------------------------------------------------------------------------------
def free_port_pair() -> int:
    """A port P with P and P + 1 both free on loopback now."""
    for _ in range(100):
        with socket.socket() as s:
            s.bind((HOST, 0))
            port = s.getsockname()[1]
        try:
            check_port_free(port)
            check_port_free(port + 1)
        except InputError:
            continue
        return port
    raise AssertionError("no two consecutive free ports")


def other_addresses() -> list[str]:
    """This machine's non-loopback addresses (``hostname -I`` and the default routes' source
    addresses; a UDP connect sends nothing)."""
    found: set[str] = set()
    try:
        out = subprocess.run(["hostname", "-I"], capture_output=True, text=True, timeout=5)
        found.update(out.stdout.split())
    except (OSError, subprocess.SubprocessError):
        pass
    for family, probe in ((socket.AF_INET, "192.0.2.1"), (socket.AF_INET6, "2001:db8::1")):
        try:
            with socket.socket(family, socket.SOCK_DGRAM) as s:
                s.connect((probe, 9))
                found.add(s.getsockname()[0])
        except OSError:
            pass
    keep = []
    for a in found:
        ip = ipaddress.ip_address(a)
        if not (ip.is_loopback or ip.is_link_local or ip.is_unspecified):
            keep.append(a)
    return sorted(keep)


def connects(addr: str, port: int) -> bool:
    try:
        with socket.create_connection((addr, port), timeout=2):
            return True
    except OSError:
        return False


def freeze(pid: int) -> None:
    """SIGSTOP ``pid`` and wait until all of it has stopped (a frozen, not a dead, proxy)."""
    os.kill(pid, signal.SIGSTOP)
    deadline = time.monotonic() + 5
    while Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "T":
        assert time.monotonic() < deadline, f"process {pid} did not stop"
        time.sleep(0.01)
    time.sleep(0.1)  # every thread, not just the first


def log_ticks(log: RunLog, plan: Plan, start: int, count: int) -> None:
    """``count`` twin ticks at 10 Hz from tick ``start``: grids, maxima, a camera frame, an event."""
    for i in range(start, start + count):
        log.set_time(0.1 * i, i // 10)
        field = bump(plan, (20.0 + 0.01 * i, 20.0), 30.0 + (i % 7))
        log.predicted(field, float(field.max()))
        log.measured(field + 1.0, float(field.max()) + 1.0)
        log.camera_frame(np.full((120, 160), float(field.max()), dtype=np.float32))
        if i % 10 == 0:
            log.event(f"tick {i}")


def read_when_closed(path: Path, timeout_s: float = 20.0) -> Recording:
    """The recording at ``path`` once it holds the final state (another process writes it)."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            rec = read_recording(path)
            if rec.closed:
                return rec
        except InputError:
            pass  # not even a header yet
        assert time.monotonic() < deadline, f"{path} never got the final state"
        time.sleep(0.2)


def store_id(recording_id: str) -> bytes:
    """How rerun 0.41's messages name a recording (protobuf StoreId: kind Recording, the
    recording id, the application id "laserfold"), as it appears on the wire."""
    rid = recording_id.encode()
    return b"\x08\x01\x12" + bytes([len(rid)]) + rid + b"\x1a\x0b\n\tlaserfold"


def grpc_web_read(
    port: int, origin: str, wanted: list[bytes], timeout_s: float = 10.0
) -> tuple[http.client.HTTPResponse, bytes]:
    """What the web viewer does in the browser: POST ReadMessages as gRPC-web from its page's
    Origin. Returns the response and the bytes read until every ``wanted`` one was seen."""
    conn = http.client.HTTPConnection(HOST, port, timeout=timeout_s)
    conn.request(
        "POST",
        READ_MESSAGES,
        body=b"\x00\x00\x00\x00\x00",  # one gRPC-web frame: an empty ReadMessagesRequest
        headers={
            "Origin": origin,
            "Content-Type": "application/grpc-web+proto",
            "Accept": "application/grpc-web+proto",
            "X-Grpc-Web": "1",
        },
    )
    response = conn.getresponse()
    data = b""
    deadline = time.monotonic() + timeout_s
    try:
        while not all(w in data for w in wanted) and time.monotonic() < deadline:
            chunk = response.read1(65536)
            if not chunk:
                break
            data += chunk
    except (TimeoutError, http.client.IncompleteRead):
        pass  # read what came, until the time is up or the proxy went away
    conn.close()
    return response, data


@pytest.fixture
def view() -> Iterator[LiveView]:
    v = LiveView(free_port_pair()).start()
    yield v
    v.stop()


# --- the pure parts -------------------------------------------------------------------------
def test_urls_name_the_proxy_as_the_browser_sees_it() -> None:
    v = LiveView(9090)
    assert v.grpc_url == "rerun+http://127.0.0.1:9091/proxy"
    assert v.web_url == "http://127.0.0.1:9090/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A9091%2Fproxy"
    assert v.ssh_command("lab-box") == (
        "ssh -N -L 9090:127.0.0.1:9090 -L 9091:127.0.0.1:9091 lab-box"
    )
    assert v.web_url in v.announcement() and "ssh -N -L" in v.announcement()
    for bad in (0, 65535, -1, True):
        with pytest.raises(InputError, match="live view port must be 1 to 65534"):
            LiveView(bad)


def test_rerun_cli_is_the_packaged_binary() -> None:
    exe = rerun_executable()
    assert exe.name == "rerun" and exe.parent.name == "rerun_cli"
    assert b"rerun-cli 0.41" in subprocess.run([exe, "--version"], capture_output=True).stdout


def test_a_missing_rerun_cli_is_a_clear_error(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr("importlib.util.find_spec", lambda name: None)
    monkeypatch.setattr(sys, "executable", str(tmp_path / "python"))
    monkeypatch.setenv("PATH", str(tmp_path))
    with pytest.raises(InputError, match="the rerun CLI was not found"):
        rerun_executable()
    with pytest.raises(InputError, match=f"cannot run {tmp_path / 'rerun'} "):
        LiveView(free_port_pair(), executable=tmp_path / "rerun").start()


# --- the real proxy -------------------------------------------------------------------------
def test_listens_on_loopback_only(view: LiveView) -> None:
    assert view.running
    assert connects(HOST, view.web_port) and connects(HOST, view.grpc_port)
    # what a browser loads through the tunnel: the page, its script and the viewer's wasm
    for path, kind in [("/", "text/html"), ("/re_viewer.js", "text/javascript"),
                       ("/re_viewer_bg.wasm", "application/wasm")]:  # fmt: skip
        conn = http.client.HTTPConnection(HOST, view.web_port, timeout=10)
        conn.request("GET", path)
        response = conn.getresponse()
        body = response.read()
        assert response.status == 200 and kind in response.getheader("content-type", ""), path
        assert b"re_viewer.js" in body if path == "/" else len(body) > 100_000, path
        if path == "/":  # the page hands its ?url= (web_url's) to the viewer
            assert b'url: query.getAll("url")' in body
    addresses = other_addresses()
    if not addresses:
        pytest.skip("this machine has no address but loopback")
    # the probe can see a server bound to every interface, so a refusal means something
    with socket.create_server(("", 0)) as control:
        assert all(connects(a, control.getsockname()[1]) for a in addresses if "." in a)
    for addr in addresses:
        assert not connects(addr, view.web_port), addr
        assert not connects(addr, view.grpc_port), addr


def test_analytics_off_in_a_private_config_and_ours_untouched(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "user-config"))
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "user-data"))
    with LiveView(free_port_pair()) as v:
        assert v._proc is not None
        environ = Path(f"/proc/{v._proc.pid}/environ").read_bytes().split(b"\0")
        env = dict(e.decode().split("=", 1) for e in environ if b"=" in e)
        config = Path(env["XDG_CONFIG_HOME"]) / "rerun" / "analytics.json"
        assert json.loads(config.read_text())["analytics_enabled"] is False
        home = config.parent.parent.parent
    assert not (tmp_path / "user-config").exists() and not (tmp_path / "user-data").exists()
    assert not home.exists()  # the private directory goes with the view


def test_a_runlog_reaches_the_proxy_and_a_late_viewer_gets_all_of_it(
    view: LiveView, tmp_path: Path
) -> None:
    plan = two_face_plan()
    path = tmp_path / "run.rrd"
    log = RunLog(path, job_id="live-1", plan=plan, live_url=view.grpc_url)
    log_ticks(log, plan, 0, 30)
    log.close("completed", "all commands executed")
    # a viewer connecting after the job: the proxy kept it all for late viewers
    origin = f"http://127.0.0.1:{view.web_port}"
    response, data = grpc_web_read(view.grpc_port, origin, [store_id("live-1")])
    assert response.status == 200
    assert response.getheader("access-control-allow-origin") == origin
    assert response.getheader("content-type") == "application/grpc-web+proto"
    assert store_id("live-1") in data  # messages of this job's recording
    # and a second rerun reading the proxy saves a recording our reader finds complete
    copy = tmp_path / "copy.rrd"
    exe = rerun_executable()
    (tmp_path / "client").mkdir()
    client = subprocess.Popen(
        [exe, "--bind", HOST, "--port", str(free_port_pair()), "--save", copy, view.grpc_url],
        env=rerun_env(exe, tmp_path / "client"),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        live = read_when_closed(copy)
    finally:
        client.terminate()
        client.wait(10)
    record = read_recording(path)
    assert live.problems == [] and live.job_id == "live-1" and live.plan == plan
    assert live.final_state == "completed" and live.final_reason == "all commands executed"
    np.testing.assert_array_equal(live.predicted_max.t, record.predicted_max.t)
    np.testing.assert_array_equal(live.predicted_max.value, record.predicted_max.value)
    np.testing.assert_array_equal(live.predicted.fields, record.predicted.fields)
    assert [e.text for e in live.events] == [e.text for e in record.events]


@pytest.mark.parametrize("fault", ["killed", "frozen", "never there"])
def test_a_dead_proxy_never_holds_up_the_job_or_its_file(
    view: LiveView, tmp_path: Path, fault: str
) -> None:
    plan = two_face_plan()
    path = tmp_path / "run.rrd"
    url = view.grpc_url if fault != "never there" else LiveView(free_port_pair()).grpc_url
    t0 = time.monotonic()
    log = RunLog(path, job_id="dies", plan=plan, live_url=url)
    assert time.monotonic() - t0 < CLOSE_BOUND_S  # rerun's sink alone would wait 5 s here
    log_ticks(log, plan, 0, 20)
    assert view._proc is not None
    pid = view._proc.pid
    if fault == "killed":
        os.kill(pid, signal.SIGKILL)
        view._proc.wait(5)
    elif fault == "frozen":
        freeze(pid)
    try:
        t0 = time.monotonic()
        log_ticks(log, plan, 20, 100)  # ten seconds of job, with camera frames
        logging_s = time.monotonic() - t0
        t0 = time.monotonic()
        log.close("completed", "all commands executed")
        close_s = time.monotonic() - t0
    finally:
        if fault == "frozen":
            os.kill(pid, signal.SIGCONT)
    assert close_s < CLOSE_BOUND_S, f"close took {close_s:.2f} s with the proxy {fault}"
    assert logging_s < 5.0, f"120 ticks took {logging_s:.2f} s with the proxy {fault}"
    rec = read_recording(path)
    assert rec.problems == [] and rec.closed and rec.final_state == "completed"
    assert len(rec.predicted_max) == len(rec.measured_max) == 120
    assert [e.text for e in rec.events][-1] == "tick 110"


def test_the_proxy_buffer_stays_within_its_memory_limit() -> None:
    """200 MB of incompressible images and no viewer: the proxy's memory stops growing once
    its buffer is full, so the second 100 MB adds nothing beyond the limit's worth."""
    with LiveView(free_port_pair(), memory_limit_mb=16) as view:
        assert view._proc is not None
        statm = Path(f"/proc/{view._proc.pid}/statm")
        rec = rr.RecordingStream("laserfold", recording_id="memory")
        rec.set_sinks(rr.GrpcSink(view.grpc_url))
        rng = np.random.default_rng(0)
        rss_mb = []
        for half in range(2):
            for i in range(650 * half, 650 * (half + 1)):  # 240 × 320 × 2 bytes each
                rec.set_time("fab_time", duration=0.1 * i)
                rec.log("img", rr.DepthImage(rng.integers(0, 65535, (240, 320), dtype=np.uint16)))
            rec.flush(timeout_sec=30)
            time.sleep(0.5)
            rss_mb.append(int(statm.read_text().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6)
        rec.disconnect()
    # quiet host: ≈ 60 MB after either half (33 MB of program, the 16 MB buffer, gRPC's
    # buffers); a loaded host leaves more in flight (100 MB seen once); the default 1 GiB
    # limit held 345 MB after 300 MB
    assert rss_mb[1] - rss_mb[0] < 32, f"the proxy grew {rss_mb[0]:.0f} -> {rss_mb[1]:.0f} MB"
    assert rss_mb[1] < 150, f"the proxy holds {rss_mb[1]:.0f} MB"


def test_stop_terminates_and_frees_the_ports(view: LiveView) -> None:
    assert view._proc is not None
    pid = view._proc.pid
    view.stop()
    view.stop()  # twice is fine
    assert not view.running
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)
    check_port_free(view.web_port)
    check_port_free(view.grpc_port)


def test_a_killed_owner_takes_its_viewer_along() -> None:
    """kill -9 of the process that started the viewer (a daemon, say): the viewer goes too, so
    a restarted daemon finds its ports free."""
    port = free_port_pair()
    script = (
        "import sys, time\n"
        "from laserfold.controller.live_view import LiveView\n"
        f"v = LiveView({port}).start()\n"
        "print(v._proc.pid, flush=True)\n"
        "time.sleep(60)\n"
    )
    owner = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    assert owner.stdout is not None
    child = int(owner.stdout.readline())
    assert connects(HOST, port + 1)
    owner.kill()
    owner.wait(10)
    # its main thread ends at once, the rest within a second (measured), freeing the ports
    deadline = time.monotonic() + 5
    while True:
        try:
            check_port_free(port)
            check_port_free(port + 1)
            break
        except InputError:
            assert time.monotonic() < deadline, "the viewer outlived its owner"
            time.sleep(0.05)
    stat = Path(f"/proc/{child}/stat")
    if stat.exists():  # reaped already by a real init, else only its zombie is left
        assert stat.read_text().rsplit(")", 1)[1].split()[0] == "Z"


def test_a_busy_port_is_refused_before_anything_starts() -> None:
    port = free_port_pair()
    for busy in (port, port + 1):
        with socket.create_server((HOST, busy)):
            v = LiveView(port)
            with pytest.raises(InputError, match=f"port {busy} on 127.0.0.1 is not free"):
                v.start()
            assert v._proc is None


@pytest.mark.parametrize("fault", ["killed", "frozen"])
def test_a_dead_or_hung_viewer_is_restarted_for_the_next_job(view: LiveView, fault: str) -> None:
    assert view._proc is not None and view.answering()
    first = view._proc.pid
    if fault == "killed":
        view._proc.kill()
        view._proc.wait(5)
        assert not view.running
    else:
        freeze(first)
        assert view.running and not view.answering(timeout_s=0.5)
    assert view.ensure_running() and view.running and view.answering()
    assert view._proc.pid != first and connects(HOST, view.grpc_port)


# --- the command line -----------------------------------------------------------------------
def _run(
    tmp_path: Path, *extra: str, env: dict[str, str] | None = None
) -> subprocess.CompletedProcess[str]:
    plan = tmp_path / "plan.json"
    save_plan(make_plan(GOOD), plan)
    machine = tmp_path / "machine.toml"
    machine.write_text(LENIENT_MACHINE)
    marker = f"sim://?time_scale=20&log={tmp_path / 'exec.jsonl'}"
    return subprocess.run(
        [LASERFOLD, "run", str(plan), "--marker", marker, "--camera", "none",
         "--machine", str(machine), "--state-dir", str(tmp_path / "state"), *extra],
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, **(env or {})},
    )  # fmt: skip


@pytest.mark.parametrize("which", ["web", "proxy"])
def test_run_with_a_busy_live_port_exits_2_and_sends_nothing(tmp_path: Path, which: str) -> None:
    port = free_port_pair()
    busy = port if which == "web" else port + 1
    with socket.create_server((HOST, busy)):
        out = _run(tmp_path, "--rrd", str(tmp_path / "run.rrd"), "--live-port", str(port))
    assert out.returncode == 2, out.stderr
    assert out.stderr.strip() == (
        f"laserfold: live view: port {busy} on 127.0.0.1 is not free (Address already in use)"
    )
    assert not (tmp_path / "exec.jsonl").exists()  # the simulated marker was never opened
    assert not (tmp_path / "state").exists() and not (tmp_path / "run.rrd").exists()


def test_run_live_port_needs_a_recording(tmp_path: Path) -> None:
    out = _run(tmp_path, "--live-port", str(free_port_pair()))
    assert out.returncode == 2
    assert "--live-port streams the recording: give --rrd too" in out.stderr
    assert not (tmp_path / "exec.jsonl").exists()


def test_run_streams_live_and_reports_the_url(tmp_path: Path) -> None:
    port = free_port_pair()
    # a user who never ran rerun: its first-run banner must not reach our output
    fresh = {"XDG_CONFIG_HOME": str(tmp_path / "cfg"), "XDG_DATA_HOME": str(tmp_path / "data")}
    args = ["--rrd", str(tmp_path / "run.rrd"), "--live-port", str(port), "--json"]
    out = _run(tmp_path, *args, env=fresh)
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout)
    view = LiveView(port)
    assert result["state"] == "completed" and result["live_url"] == view.web_url
    assert out.stderr.splitlines() == view.announcement().splitlines()
    check_port_free(port)  # the viewer went with the job
    check_port_free(port + 1)
    assert read_recording(tmp_path / "run.rrd").final_state == "completed"


# --- the daemon -----------------------------------------------------------------------------
@pytest.mark.slow
def test_the_daemon_owns_one_viewer_that_every_job_streams_to(tmp_path: Path) -> None:
    port = free_port_pair()
    d = DaemonProcess(tmp_path, f"sim://?time_scale=20&log={tmp_path / 'exec.jsonl'}")
    with d.config.open("a") as f:
        f.write(f"live_port = {port}\n")
    view = LiveView(port)
    d.start()
    try:
        assert d.call("status")["live_url"] == view.web_url
        assert f"live view: {view.web_url}" in d.cli("status").stdout
        assert f"INFO laserfold.daemon: live view: {view.web_url}" in d.log()
        # one browser connection, opened before the first job, sees both jobs
        names = [store_id("1-0"), store_id("2-0")]  # job 1 and 2, run 0 each
        with ThreadPoolExecutor(1) as pool:
            reading = pool.submit(
                grpc_web_read, view.grpc_port, f"http://localhost:{port}", names, 60.0
            )
            plan = make_plan(GOOD).model_dump_json()
            for _ in range(2):
                job = d.call("submit", plan=plan, name="plan.json")
                d.wait_state(job["id"], {"completed"})
            response, data = reading.result(70)
        assert response.status == 200 and all(n in data for n in names), d.log()
        for n in (1, 2):
            assert read_recording(tmp_path / "state" / "runs" / f"job-{n}.rrd").closed
        assert d.stop(signal.SIGTERM) == 0
        check_port_free(port)  # the viewer went with the daemon
        check_port_free(port + 1)
    finally:
        if d.proc is not None and d.proc.poll() is None:
            d.stop(signal.SIGKILL)


def test_the_daemon_refuses_to_start_on_a_busy_live_port(tmp_path: Path) -> None:
    port = free_port_pair()
    d = DaemonProcess(tmp_path, "sim://")
    with d.config.open("a") as f:
        f.write(f"live_port = {port}\n")
    with socket.create_server((HOST, port + 1)):
        out = subprocess.run(
            [LASERFOLD, "serve", "--config", str(d.config)],
            capture_output=True,
            text=True,
            timeout=60,
        )
    assert out.returncode == 2, out.stderr
    assert f"laserfold: live view: port {port + 1} on 127.0.0.1 is not free" in out.stderr
    assert not d.socket.exists()
