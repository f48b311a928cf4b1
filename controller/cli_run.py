"""Commands that run jobs: ``run`` (foreground), ``serve`` (the daemon) and its client commands
``submit``, ``status``, ``pause``, ``resume``, ``abort``, ``jobs``; and ``demo``.

The client commands are thin: one JSON-RPC call each, the daemon's answer printed as is with
``--json``. A daemon error that is the caller's fault (bad plan, unknown job, a job in the wrong
state) exits 2; no daemon on the socket exits 1.
"""

from __future__ import annotations

import os
import signal
import sys
from contextlib import ExitStack
from pathlib import Path
from typing import TYPE_CHECKING, Any

import typer

from laserfold.planner.errors import InputError

from .cli_common import JsonOption, command, emit, fail
from .cli_common import progress as progress_bar
from .lookahead import DEFAULT_LOOKAHEAD, MAX_LOOKAHEAD

if TYPE_CHECKING:
    from .executor import RunOptions
    from .jobs import Job
    from .journal import Journal
    from .live_view import LiveView

SocketOption = typer.Option(
    None,
    "--socket",
    help="The daemon's control socket (default: $LASERFOLD_SOCKET, else the daemon's default).",
)


def socket_path_or_default(path: str | None) -> str:
    """``--socket``, else ``$LASERFOLD_SOCKET``, else the daemon configuration's default (read
    only when needed: the configuration module imports pydantic, too slow for ``--help``)."""
    if path:
        return path
    if os.environ.get("LASERFOLD_SOCKET"):
        return os.environ["LASERFOLD_SOCKET"]
    from .config import DaemonConfig

    return str(DaemonConfig().socket)


def default_state_dir() -> Path:
    base = os.environ.get("XDG_STATE_HOME") or str(Path.home() / ".local" / "state")
    return Path(base) / "laserfold"


# --- foreground ------------------------------------------------------------------------------
def job_summary(job: Job, journal: Journal, snapshot: dict[str, Any]) -> dict[str, Any]:
    """What ``run`` and ``demo`` report about a finished run."""
    return {
        "job": job.id,
        "state": job.state.value,
        "reason": job.reason,
        "dry_run": job.dry_run,
        "commands": job.commands,
        "executed": job.checkpoint + 1,
        "rrd": job.rrd,
        "planned_time_s": snapshot.get("planned_s"),
        "machine_time_s": machine_time_s(journal, job.id),
        "predicted_peak_c": snapshot.get("predicted_peak_c"),
        "measured_peak_c": snapshot.get("measured_peak_c"),
        "journal": str(journal.path),
    }


def machine_time_s(journal: Journal, job_id: int) -> float | None:
    """How long the commands took on the marker's clock: from the first one's start to the
    last one's end as the marker dated them (not the wall time of the run, which includes
    connecting, cooling down first and a host's streaming delays before the first block)."""
    spans = [
        (r.started_fab_s, r.finished_fab_s)
        for r in journal.executed(job_id)
        if r.started_fab_s is not None and r.finished_fab_s is not None
    ]
    if not spans:
        return None
    return max(end for _, end in spans) - min(start for start, _ in spans)


LivePortOption = typer.Option(
    None,
    "--live-port",
    help="Serve rerun's web viewer on 127.0.0.1:PORT while the job runs (its data on PORT+1).",
)


def start_live_view(stack: ExitStack, port: int | None) -> LiveView | None:
    """The live view on ``port`` (stopped when ``stack`` closes), announced on stderr; None
    without a port. A busy port is an InputError here, before any job exists."""
    if port is None:
        return None
    from .live_view import LiveView

    view = stack.enter_context(LiveView(port))
    print(view.announcement(), file=sys.stderr)
    return view


def run_foreground(
    journal: Journal, job_id: int, machine: Any, options: RunOptions, quiet: bool
) -> tuple[Job, dict[str, Any]]:
    """Run a journalled job in this process with a progress bar; Ctrl-C = hold and stop."""
    from .executor import Control, execute_job

    control = Control()
    last: dict[str, Any] = {}
    previous = signal.signal(
        signal.SIGINT, lambda s, f: control.request("stop", "interrupted (Ctrl-C)")
    )
    previous_term = signal.signal(
        signal.SIGTERM, lambda s, f: control.request("stop", "interrupted (SIGTERM)")
    )
    try:
        total = journal.job(job_id).commands
        with progress_bar(total, "running", quiet) as advance:
            done = [0]

            def tick(snap: dict[str, Any]) -> None:
                last.update(snap)
                step = snap["done"] - done[0]
                done[0] = snap["done"]
                pm, mm = snap.get("predicted_max_c"), snap.get("measured_max_c")
                text = f"#{snap.get('command')} {snap['state']}"
                if pm is not None:
                    text += f" twin {pm:.0f} °C"
                if mm is not None:
                    text += f" cam {mm:.0f} °C"
                advance(step, text)

            options.on_tick = tick
            job = execute_job(journal, job_id, machine, control, options)
    finally:
        signal.signal(signal.SIGINT, previous)
        signal.signal(signal.SIGTERM, previous_term)
    return job, last


@command("run")
def run_cmd(
    plan: Path = typer.Argument(None, help="plan.json to execute."),
    marker: str = typer.Option(
        None, "--marker", help="Marker URL (default: the machine profile's)."
    ),
    camera: str = typer.Option(None, "--camera", help="Camera URL, or 'none'."),
    rrd: Path = typer.Option(None, "--rrd", help="Write the recording here (default: none)."),
    machine_file: Path = typer.Option(None, "--machine", help="Machine profile TOML."),
    state_dir: Path = typer.Option(None, "--state-dir", help="Journal directory."),
    dry_run: bool = typer.Option(False, "--dry-run", help="Same motion and timing, beam off."),
    resume: int = typer.Option(
        None, "--resume", help="Continue this interrupted job of the journal instead."
    ),
    lookahead: int = typer.Option(
        DEFAULT_LOOKAHEAD,
        "--lookahead",
        help=f"Blocks queued beyond the one running (0 to {MAX_LOOKAHEAD}, see docs).",
    ),
    live_port: int = LivePortOption,
    as_json: bool = JsonOption,
) -> None:
    """Run one job in the foreground: validate, stream, twin, camera, guard, journal, log."""
    from laserfold.planner.profiles import load_machine

    from .camera_urls import check_camera_url
    from .executor import REFUSED, RunOptions
    from .jobs import JobState
    from .journal import Journal, JournalError, StateLock, check_free_space
    from .marker_urls import check_marker_url
    from .validate import validate_plan_file

    if (plan is None) == (resume is None):
        raise InputError("give either a plan file or --resume JOB")
    if not 0 <= lookahead <= MAX_LOOKAHEAD:
        raise InputError(f"--lookahead must be 0 to {MAX_LOOKAHEAD}, not {lookahead}")
    machine = load_machine(machine_file)
    updates: dict[str, Any] = {}
    if marker is not None:
        updates["marker"] = machine.marker.model_copy(update={"url": marker})
    if camera is not None:
        updates["camera"] = machine.camera.model_copy(update={"url": camera})
    machine = machine.model_copy(update=updates)
    check_marker_url(machine.marker.url)
    check_camera_url(machine.camera.url)
    if rrd is not None and not rrd.parent.is_dir():
        raise InputError(f"{rrd}: directory {rrd.parent} does not exist")
    if live_port is not None and rrd is None:
        raise InputError("--live-port streams the recording: give --rrd too")
    # a plan that cannot run leaves nothing behind: validated before the journal exists
    validated = None if plan is None else validate_plan_file(plan, machine)
    directory = state_dir or default_state_dir()
    with ExitStack() as stack:
        # the live port first: a busy port is bad input that leaves no state directory behind
        view = start_live_view(stack, live_port)
        stack.callback(StateLock(directory, "laserfold run").release)
        if validated is not None:
            check_free_space(directory, len(validated[1].encode()), len(validated[0].commands))
        journal = Journal(directory / "journal.sqlite3")
        if validated is None:
            job = _resumable(journal, resume, machine)
            check_free_space(directory, 0, job.commands)
        else:
            parsed, text = validated
            job = journal.create_job(
                plan.name, text, len(parsed.commands), dry_run=dry_run, submitted_by=None
            )
        live_url = None if view is None else view.grpc_url
        options = RunOptions(rrd=rrd, live_url=live_url, pause_ends_run=True, lookahead=lookahead)
        try:
            final, snap = run_foreground(journal, job.id, machine, options, as_json)
        except JournalError as e:  # the fault path could not record either: laser is off
            raise fail(f"job {job.id}: {e}", 1) from None
        if validated is not None and final.state is JobState.FAILED:
            if journal.discard_unstarted(final.id) and not final.reason.startswith(REFUSED):
                raise fail(f"the job did not start: {final.reason}", 1)
        if final.state is JobState.FAILED and final.reason.startswith(REFUSED):
            # the firmware cannot run the plan as planned (its settings): bad input, nothing sent
            raise InputError(final.reason.removeprefix(REFUSED))
    result = job_summary(final, journal, snap)
    if view is not None:
        result["live_url"] = view.web_url
    human = f"job {final.id} {final.state.value}: {final.reason}"
    if final.rrd:
        human += f"\nwrote {final.rrd} (view: {view_command(Path(final.rrd))})"
    if final.state is JobState.INTERRUPTED:
        human += "\n" + resume_hint(final.id, state_dir, machine_file)
    emit(result, as_json, human)
    if final.state is not JobState.COMPLETED:
        # 130 when the operator stopped it (Ctrl-C, SIGTERM); a guard or a fault is a failure
        raise typer.Exit(130 if final.reason.startswith("interrupted (") else 1)


def resume_hint(job_id: int, state_dir: Path | None, machine_file: Path | None) -> str:
    """The command that continues an interrupted foreground job, for the operator to copy."""
    import shlex

    words = [_program(), "run", "--resume", str(job_id)]
    if state_dir is not None:
        words += ["--state-dir", str(state_dir)]
    if machine_file is not None:
        words += ["--machine", str(machine_file)]
    return "resume it with: " + shlex.join(words)


def _program() -> str:
    """How to call ``laserfold`` from any shell: the script beside this Python (the venv's
    bin/), which works without activating the venv; else the bare name."""
    beside = Path(sys.executable).parent / "laserfold"
    return str(beside) if beside.exists() else "laserfold"


def view_command(rrd: Path) -> str:
    """The shell command that opens ``rrd`` in rerun's viewer, without activating the venv:
    the ``rerun`` script beside this Python, else rerun's module run by this Python."""
    import shlex

    beside = Path(sys.executable).parent / "rerun"
    words = [str(beside)] if beside.exists() else [sys.executable, "-m", "rerun"]
    return shlex.join([*words, str(rrd)])


def _resumable(journal: Journal, job_id: int, machine: Any) -> Job:
    """Job ``job_id`` of a foreground journal, if it can continue on ``machine``."""
    from .jobs import JobState
    from .journal import JournalError
    from .validate import validate_plan_text

    try:
        job = journal.job(job_id)
    except JournalError as e:
        raise InputError(f"{journal.path}: {e}") from None
    if job.state is not JobState.INTERRUPTED:
        raise InputError(f"job {job_id} is {job.state.value}, not interrupted: nothing to resume")
    validate_plan_text(journal.plan_text(job_id), job.name, machine)
    return journal.set_state(job_id, JobState.QUEUED, "resumed in the foreground")


# --- the daemon and its clients ----------------------------------------------------------------
@command("serve")
def serve_cmd(
    config: Path = typer.Option(
        None,
        "--config",
        help="Daemon TOML configuration (required; the README's daemon section shows one).",
    ),
) -> None:
    """Run the daemon: one job at a time from a queue, controlled over a Unix socket."""
    if config is None:
        # the built-in defaults put the socket in /run and the journal in /var/lib: right for
        # the packaged service, which names its configuration, and wrong for anyone else
        raise InputError(
            "serve needs --config FILE (the daemon's marker, camera, socket and state "
            "directory); the README's daemon section shows one"
        )
    from .config import load_config
    from .daemon import Daemon, setup_logging

    listener = setup_logging()
    try:
        Daemon(load_config(config)).serve()
    finally:
        listener.stop()


def _call(socket_path: str | None, method: str, **params: Any) -> Any:
    from .rpc import BAD_INPUT, CONFLICT, NOT_FOUND, RpcClient, RpcError, RpcUnavailable

    try:
        with RpcClient(socket_path_or_default(socket_path)) as client:
            return client.call(method, **params)
    except RpcUnavailable as e:
        raise fail(str(e), 1) from None
    except RpcError as e:
        status = 2 if e.code in (BAD_INPUT, CONFLICT, NOT_FOUND) else 1
        raise fail(str(e), status) from None


def _job_line(job: dict[str, Any]) -> str:
    done = job["checkpoint"] + 1
    return f"job {job['id']} {job['state']} {done}/{job['commands']} {job['name']}" + (
        f" — {job['reason']}" if job["reason"] else ""
    )


@command("submit")
def submit_cmd(
    plan: Path = typer.Argument(..., help="plan.json to queue."),
    dry_run: bool = typer.Option(False, "--dry-run", help="Same motion and timing, beam off."),
    socket_path: str | None = SocketOption,
    as_json: bool = JsonOption,
) -> None:
    """Queue a plan on the daemon (validated there against the real machine)."""
    from laserfold.planner.planfile import MAX_PLAN_BYTES
    from laserfold.planner.schema import read_text_file

    text = read_text_file(plan, "plan", MAX_PLAN_BYTES)
    job = _call(socket_path, "submit", plan=text, name=plan.name, dry_run=dry_run)
    emit(job, as_json, _job_line(job))


StateDirOption = typer.Option(
    None,
    "--state-dir",
    help="Read this state directory's journal instead of asking the daemon (works while "
    "the daemon is down, and for foreground runs).",
)


def _read_journal(state_dir: Path) -> Journal:
    """The journal of ``state_dir``, which must exist (this never creates one)."""
    from .journal import Journal

    path = state_dir / "journal.sqlite3"
    if not path.is_file():
        raise InputError(f"{state_dir}: no journal here (journal.sqlite3 not found)")
    return Journal(path)


def _journal_status(state_dir: Path, job: int | None) -> dict[str, Any]:
    """What ``status`` reports, from the journal alone: no progress, no live view."""
    from .jobs import JobState
    from .journal import JournalError

    journal = _read_journal(state_dir)
    try:
        running = journal.jobs((JobState.RUNNING,))
        out: dict[str, Any] = {
            "running": running[0].id if running else None,
            "queued": [j.id for j in journal.jobs((JobState.QUEUED,))],
            "journal": str(journal.path),
        }
        if job is not None:
            out["job"] = journal.job(job).to_json()
        elif running:
            out["job"] = running[0].to_json()
    except JournalError as e:
        raise InputError(f"{journal.path}: {e}") from None
    finally:
        journal.close()
    return out


@command("status")
def status_cmd(
    job: int = typer.Argument(None, help="A job number (default: the running job)."),
    socket_path: str | None = SocketOption,
    state_dir: Path | None = StateDirOption,
    as_json: bool = JsonOption,
) -> None:
    """The daemon's state: running and queued jobs, progress of the running one."""
    if state_dir is not None:
        result = _journal_status(state_dir, job)
    else:
        result = _call(socket_path, "status", **({} if job is None else {"job": job}))
    lines = [f"running: {result['running']}", f"queued: {result['queued']}"]
    if "live_url" in result:
        lines.append(f"live view: {result['live_url']}")
    if "job" in result:
        lines.append(_job_line(result["job"]))
    emit(result, as_json, "\n".join(lines))


def _job_command(method: str, summary: str) -> None:
    """Register ``laserfold METHOD JOB``: one RPC on one job, the job printed back."""

    def run(
        job: int = typer.Argument(..., help="The job number."),
        socket_path: str | None = SocketOption,
        as_json: bool = JsonOption,
    ) -> None:
        result = _call(socket_path, method, job=job)
        emit(result, as_json, _job_line(result))

    run.__doc__ = summary
    run.__name__ = f"{method}_cmd"
    command(method)(run)


_job_command("pause", "Hold the running job (laser off) until resumed.")
_job_command(
    "resume", "Continue a paused or interrupted job from its checkpoint, after the cool-down."
)
_job_command("abort", "End a job: laser off, nothing more is sent.")


@command("jobs")
def jobs_cmd(
    socket_path: str | None = SocketOption,
    state_dir: Path | None = StateDirOption,
    as_json: bool = JsonOption,
) -> None:
    """Every job the daemon's journal knows."""
    if state_dir is not None:
        journal = _read_journal(state_dir)
        try:
            result = {"jobs": [j.to_json() for j in journal.jobs()]}
        finally:
            journal.close()
    else:
        result = _call(socket_path, "jobs")
    emit(result, as_json, "\n".join(_job_line(j) for j in result["jobs"]) or "no jobs")


# --- the demo ----------------------------------------------------------------------------------
DEMO_MODEL = "antenna"
#: --marker-kind → the simulated marker's URL scheme
DEMO_MARKERS = {"grbl": "sim", "lmc": "sim-lmc"}


@command("demo")
def demo_cmd(
    out: Path = typer.Option(
        Path("laserfold-demo"), "-o", "--output", help="Directory for every output."
    ),
    model: str = typer.Option(DEMO_MODEL, "--model", help="The built-in model to make."),
    time_scale: float = typer.Option(
        10.0, "--time-scale", help="Simulated machine seconds per real second."
    ),
    samples: int = typer.Option(20, "--samples", help="Roadmap samples of the planner."),
    check_refine: int = typer.Option(
        2,
        "--check-refine",
        help="As plan's: replay the plan on cells this many times smaller and re-plan below "
        "T_u when its part exceeds T_u by more than 2 °C there (0: skip).",
    ),
    marker_kind: str = typer.Option(
        "grbl",
        "--marker-kind",
        help="The simulated marker: grbl (G-code over a serial line) or lmc (a BJJCZ galvo "
        "board over USB).",
    ),
    live_port: int = LivePortOption,
    as_json: bool = JsonOption,
) -> None:
    """Plan a built-in model (adaptive), run it on the simulated marker and camera, review it."""
    from laserfold.planner.planfile import save_plan
    from laserfold.planner.profiles import load_machine, load_material
    from laserfold.planner.strategies import Planner
    from laserfold.planner.unfold import net_for

    from . import review_report
    from .cli_plan import plan_checked
    from .executor import RunOptions
    from .jobs import JobState
    from .journal import Journal
    from .review import review
    from .rrd_read import read_recording
    from .validate import validate_plan_file

    # the simulated camera renders at most 30 frames per wall second: beyond 50x its frames
    # would come further apart in machine time than the guard's camera timeout allows
    if not (1.0 <= time_scale <= 50.0):
        raise InputError(f"--time-scale must be between 1 and 50, not {time_scale:g}")
    if not 0 <= check_refine <= 8:
        raise InputError(f"--check-refine must be between 0 and 8, not {check_refine}")
    if marker_kind not in DEMO_MARKERS:
        raise InputError(
            f"--marker-kind must be one of {', '.join(DEMO_MARKERS)}, not {marker_kind!r}"
        )
    if live_port is not None:
        from .live_view import LiveView

        LiveView(live_port).check_free()  # before minutes of planning, not after
    out.mkdir(parents=True, exist_ok=True)
    log_path = out / "execution.jsonl"
    base = load_machine(None)
    scheme = DEMO_MARKERS[marker_kind]
    machine = base.model_copy(
        update={
            "marker": base.marker.model_copy(
                update={"url": f"{scheme}://?time_scale={time_scale:g}&log={log_path}"}
            ),
            "camera": base.camera.model_copy(update={"url": "sim://"}),
        }
    )
    net = net_for(model, machine)
    planner = Planner(net, load_material(None), machine, samples=samples)
    plan, _, _ = plan_checked(planner, "adaptive", "astar", None, check_refine, as_json)
    plan_path = out / "plan.json"
    save_plan(plan, plan_path)
    parsed, text = validate_plan_file(plan_path, machine)
    journal = Journal(out / "state" / "journal.sqlite3")
    job = journal.create_job(
        plan_path.name, text, len(parsed.commands), dry_run=False, submitted_by=None
    )
    rrd = out / "run.rrd"
    with ExitStack() as stack:
        view = start_live_view(stack, live_port)
        live_url = None if view is None else view.grpc_url
        options = RunOptions(rrd=rrd, live_url=live_url, pause_ends_run=True)
        final, snap = run_foreground(journal, job.id, machine, options, as_json)
    plot = out / "review.png"
    rec = read_recording(final.rrd or rrd)
    review_report.save_png(rec, review(rec), plot)
    result = job_summary(final, journal, snap)
    result.update(
        plan=str(plan_path),
        plot=str(plot),
        model=net.name,
        execution_log=str(log_path),
        marker_kind=marker_kind,
    )
    if view is not None:
        result["live_url"] = view.web_url
    human = (
        f"{net.name}: {len(parsed.commands)} commands planned for "
        f"{plan.summary.fabrication_time_s:.0f} s, ran {final.state.value} in "
        f"{result['machine_time_s'] or 0:.0f} s of machine time; peak predicted "
        f"{result['predicted_peak_c']:.1f} °C, measured {result['measured_peak_c']:.1f} °C\n"
        f"wrote {plan_path}, {rrd}, {plot}, {log_path}\n"
        f"view the recording: {view_command(rrd)}"
    )
    emit(result, as_json, human)
    if final.state is not JobState.COMPLETED:
        raise typer.Exit(1)
