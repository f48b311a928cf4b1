"""Live viewing of a running job in a browser on another machine: rerun's web viewer, loopback only.

Users sit at a laptop; the laser's computer is headless and reached over SSH. rerun-sdk's own
serve functions (``rr.serve_grpc``, ``rr.serve_web_viewer``) bind every interface, which would
put the job's data and a control endpoint on the lab network; the ``rerun`` CLI that ships with
the SDK takes ``--bind``. So the live view is that CLI as a child process::

    rerun --serve-web --bind 127.0.0.1 --port G --web-viewer-port W --server-memory-limit M

a gRPC message proxy on ``G`` (the job's :class:`~laserfold.controller.runlog.RunLog` streams a
copy of the recording to it; it keeps up to ``M`` for viewers that connect late and drops the
oldest data beyond, so a long job cannot eat the machine's memory) and the web viewer's page
over HTTP on ``W``. One number names both: the web viewer on ``port``, the proxy on
``port + 1``.

From a laptop: ``ssh -N -L W:127.0.0.1:W -L G:127.0.0.1:G lab-box``, then open
:attr:`LiveView.web_url` there. The page's ``?url=`` names the proxy as the *browser* sees it
(``127.0.0.1:G``), so both ports are forwarded to the same numbers; the proxy's CORS accepts
pages from ``127.0.0.1`` and ``localhost`` on any port (rerun's default), which is how the
tunnelled page looks to it.

Usage analytics: rerun's are on by default (``$XDG_CONFIG_HOME/rerun/analytics.json``). The
child runs with ``XDG_CONFIG_HOME`` and ``XDG_DATA_HOME`` in a private directory in which
``rerun analytics disable`` ran first and was checked, so the lab machine never phones home,
the user's own rerun settings stay as they were, and rerun's first-run banner lands in a file
instead of our stderr (or our ``--json`` output). The child's log goes to a file there too; its
last line is in the error when the child fails to start.

Lifetime: :meth:`LiveView.start` refuses ports already in use (an :class:`InputError` before
any job starts, so nothing is sent), starts the child and waits, bounded, until both ports
listen. :meth:`LiveView.stop` terminates it, then kills it after a bound. The child is in its
own session (a Ctrl-C at the terminal holds the job, it must not end the view before the
job's last events) and gets SIGTERM when the thread that started it dies
(``PR_SET_PDEATHSIG``), so a daemon killed with ``kill -9`` leaves no proxy holding the ports
against its own restart.

Nothing in a job ever waits for the viewer: the file is the record, the proxy a best-effort
copy (see :class:`RunLog`), and a job runs the same with no browser connected.
"""

from __future__ import annotations

import ctypes
import http.client
import importlib.util
import json
import logging
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import TracebackType
from urllib.parse import quote

from laserfold.planner.errors import InputError

log = logging.getLogger("laserfold.live_view")

#: the only interface the viewer listens on
HOST = "127.0.0.1"
#: the proxy's buffer for late viewers; a job records about 1.3-2.5 MB per minute, so this
#: keeps well over an hour of it before the oldest data goes
MEMORY_LIMIT_MB = 256
#: how long the child may take to listen on both ports (s)
START_TIMEOUT_S = 10.0
#: how long the child may take to exit after SIGTERM before it is killed (s)
STOP_TIMEOUT_S = 3.0

_PR_SET_PDEATHSIG = 1
_ANSI = re.compile(r"\x1b\[[0-9;]*m")


def rerun_executable() -> Path:
    """The ``rerun`` CLI: the binary shipped in rerun-sdk's ``rerun_cli`` package (the same
    version as the SDK, so the same protocol), else ``rerun`` next to this Python, else on PATH.

    The packaged binary is preferred to ``.venv/bin/rerun``, a Python wrapper that would run
    it as a grandchild.
    """
    spec = importlib.util.find_spec("rerun_cli")
    candidates: list[Path] = []
    if spec is not None and spec.origin is not None:
        candidates.append(Path(spec.origin).with_name("rerun"))
    candidates.append(Path(sys.executable).with_name("rerun"))
    on_path = shutil.which("rerun")
    if on_path is not None:
        candidates.append(Path(on_path))
    for path in candidates:
        if path.is_file() and os.access(path, os.X_OK):
            return path
    raise InputError(
        "live view: the rerun CLI was not found (it ships with rerun-sdk: pip install rerun-sdk)"
    )


def check_port_free(port: int) -> None:
    """Raise :class:`InputError` unless ``HOST:port`` can be listened on now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        # as a server does: a port left in TIME_WAIT by a previous viewer is free
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((HOST, port))
        except OSError as e:
            raise InputError(f"live view: port {port} on {HOST} is not free ({e.strerror})") from e


def rerun_env(exe: Path, home: Path, timeout_s: float = START_TIMEOUT_S) -> dict[str, str]:
    """The environment for a ``rerun`` child whose config lives in ``home`` (private, not the
    user's), with usage analytics turned off there by ``rerun analytics disable``, and checked.
    """
    env = dict(os.environ)
    env.update(
        XDG_CONFIG_HOME=str(home / "config"), XDG_DATA_HOME=str(home / "data"), RUST_LOG="warn"
    )
    env.pop("FORCE_RERUN_ANALYTICS", None)
    try:
        subprocess.run(
            [str(exe), "analytics", "disable"],
            env=env,
            stdin=subprocess.DEVNULL,
            capture_output=True,
            timeout=timeout_s,
            check=True,
        )
    except OSError as e:
        raise InputError(f"live view: cannot run {exe} ({e.strerror})") from e
    except subprocess.SubprocessError as e:
        raise InputError(f"live view: cannot turn rerun's usage analytics off ({e})") from e
    try:
        config = json.loads((home / "config" / "rerun" / "analytics.json").read_text())
    except (OSError, ValueError) as e:
        raise InputError(f"live view: cannot turn rerun's usage analytics off ({e})") from e
    if config.get("analytics_enabled") is not False:
        raise InputError("live view: rerun's usage analytics stayed on; not starting it")
    return env


def _listening(port: int) -> bool:
    try:
        with socket.create_connection((HOST, port), timeout=0.2):
            return True
    except OSError:
        return False


#: resolved here, not in the forked child, where loading a library could deadlock on a lock
#: another thread held at the fork
_PRCTL = ctypes.CDLL(None, use_errno=True).prctl if sys.platform == "linux" else None


def _die_with_parent() -> None:
    """In the child before exec: SIGTERM when the thread that started it dies."""
    assert _PRCTL is not None
    _PRCTL(_PR_SET_PDEATHSIG, signal.SIGTERM)


class LiveView:
    """The ``rerun`` web viewer and gRPC proxy as a child process on loopback.

    ``port`` is the web viewer's (the one to open); the proxy listens on ``port + 1``. Use as a
    context manager, or :meth:`start` then :meth:`stop` (safe to call twice).
    """

    def __init__(
        self,
        port: int,
        *,
        memory_limit_mb: int = MEMORY_LIMIT_MB,
        start_timeout_s: float = START_TIMEOUT_S,
        executable: Path | None = None,
    ) -> None:
        if isinstance(port, bool) or not isinstance(port, int) or not 1 <= port <= 65534:
            raise InputError(
                f"live view port must be 1 to 65534 (the proxy takes the next one), not {port}"
            )
        if memory_limit_mb < 1:
            raise InputError(f"live view memory limit must be at least 1 MB, not {memory_limit_mb}")
        self.web_port = port
        self.grpc_port = port + 1
        self.memory_limit_mb = memory_limit_mb
        self.start_timeout_s = start_timeout_s
        self._executable = executable
        self._proc: subprocess.Popen[bytes] | None = None
        self._home: Path | None = None

    # --- what the caller needs ---------------------------------------------------------------
    @property
    def grpc_url(self) -> str:
        """Where a recording streams to (``rr.GrpcSink``)."""
        return f"rerun+http://{HOST}:{self.grpc_port}/proxy"

    @property
    def web_url(self) -> str:
        """The page to open in a browser: the web viewer, told where the proxy is."""
        return f"http://{HOST}:{self.web_port}/?url={quote(self.grpc_url, safe='')}"

    def ssh_command(self, host: str | None = None) -> str:
        """The tunnel a remote browser needs: both ports, to the same numbers."""
        host = host or socket.gethostname()
        w, g = self.web_port, self.grpc_port
        return f"ssh -N -L {w}:{HOST}:{w} -L {g}:{HOST}:{g} {host}"

    def announcement(self) -> str:
        """Two lines for stderr: the URL to open, and how to reach it from another machine."""
        return (
            f"live view: {self.web_url}\n"
            f"  from another machine: {self.ssh_command()}  (then open the same URL there)"
        )

    # --- the child process -------------------------------------------------------------------
    @property
    def running(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    def check_free(self) -> None:
        """Raise :class:`InputError` unless both ports can be listened on now (a command that
        has long work before its job, like the demo's planning, checks first)."""
        for port in (self.web_port, self.grpc_port):
            check_port_free(port)

    def start(self) -> LiveView:
        """Start the child and wait until both ports listen; :class:`InputError` if it cannot."""
        if self.running:
            return self
        self._cleanup()
        self.check_free()
        exe = self._executable or rerun_executable()
        self._home = Path(tempfile.mkdtemp(prefix="laserfold-live-"))
        try:
            env = rerun_env(exe, self._home, self.start_timeout_s)
            self._spawn(exe, env)
            self._wait_listening()
        except BaseException:
            self.stop()
            raise
        return self

    def _spawn(self, exe: Path, env: dict[str, str]) -> None:
        assert self._home is not None
        args = [
            str(exe),
            "--serve-web",
            "--bind",
            HOST,
            "--port",
            str(self.grpc_port),
            "--web-viewer-port",
            str(self.web_port),
            "--server-memory-limit",
            f"{self.memory_limit_mb}MiB",
        ]  # fmt: skip
        with open(self._home / "rerun.log", "wb") as out:
            try:
                self._proc = subprocess.Popen(
                    args,
                    env=env,
                    stdin=subprocess.DEVNULL,
                    stdout=out,
                    stderr=subprocess.STDOUT,
                    start_new_session=True,
                    preexec_fn=_die_with_parent if _PRCTL is not None else None,  # noqa: PLW1509
                )
            except OSError as e:
                raise InputError(f"live view: cannot run {exe} ({e.strerror})") from e

    def _wait_listening(self) -> None:
        assert self._proc is not None
        deadline = time.monotonic() + self.start_timeout_s
        waiting = [self.web_port, self.grpc_port]
        while True:
            if self._proc.poll() is not None:
                raise InputError(
                    f"live view: rerun exited ({self._proc.returncode}) on ports "
                    f"{self.web_port}/{self.grpc_port}: {self._last_log_line()}"
                )
            waiting = [p for p in waiting if not _listening(p)]
            if not waiting:
                return
            if time.monotonic() > deadline:
                raise InputError(
                    f"live view: rerun did not listen on port {waiting[0]} within "
                    f"{self.start_timeout_s:g} s: {self._last_log_line()}"
                )
            time.sleep(0.05)

    def _last_log_line(self) -> str:
        assert self._home is not None
        try:
            text = (self._home / "rerun.log").read_text(errors="replace")
        except OSError:
            return "no output"
        lines = [_ANSI.sub("", line).strip() for line in text.splitlines() if line.strip()]
        return lines[-1] if lines else "no output"

    def answering(self, timeout_s: float = 1.0) -> bool:
        """Whether the web viewer answers a request now: alive, and not hung."""
        try:
            conn = http.client.HTTPConnection(HOST, self.web_port, timeout=timeout_s)
            try:
                conn.request("GET", "/")
                response = conn.getresponse()
                response.read()
                return response.status == 200
            finally:
                conn.close()
        except OSError:
            return False

    def ensure_running(self) -> bool:
        """Start the child again if it died or hangs (a daemon's view outlives jobs); False,
        logged, if that fails: a job then runs without it."""
        if self.running and self.answering():
            return True
        if self._proc is not None:
            state = "stopped answering" if self.running else f"exited ({self._proc.returncode})"
            log.warning("live view: rerun %s, starting it again", state)
            self.stop()
        try:
            self.start()
        except InputError as e:
            log.warning("%s; this job runs without the live view", e)
            return False
        return True

    def stop(self) -> None:
        """Terminate the child (SIGTERM, then SIGKILL after ``STOP_TIMEOUT_S``); idempotent."""
        proc = self._proc
        if proc is not None and proc.poll() is None:
            try:
                # the child leads its own process group: a wrapper's children go with it
                os.killpg(proc.pid, signal.SIGTERM)
                os.killpg(proc.pid, signal.SIGCONT)  # a frozen child takes its SIGTERM now
                proc.wait(timeout=STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
            except ProcessLookupError:
                proc.wait()
        self._cleanup()

    def _cleanup(self) -> None:
        if self._home is not None:
            shutil.rmtree(self._home, ignore_errors=True)
            self._home = None

    def __enter__(self) -> LiveView:
        return self.start()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()
