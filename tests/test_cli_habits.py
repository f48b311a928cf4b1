"""The command line's habits (issue #15): version and -h, words instead of Python types in
help, workflow order, light start-up, optional -o where other outputs are named, the daemon
commands reading a journal without the daemon, and a serve that refuses to guess."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from laserfold.controller import cli_common
from laserfold.controller.cli import register_commands
from laserfold.controller.cli_common import WORKFLOW, app
from laserfold.controller.daemon import log_formatter, under_journald
from laserfold.controller.journal import Journal

register_commands()
RUN = CliRunner()
ENTRY = "from laserfold.controller.cli import main; main()"
#: modules a command must not need for --help or models (each costs 0.1-2 s to import)
HEAVY = ("numpy", "pydantic", "rerun", "matplotlib", "trimesh", "numba", "scipy", "shapely")


def _commands() -> list[str]:
    import typer.main

    group = typer.main.get_command(app)
    return group.list_commands(None)  # type: ignore[attr-defined]


def test_version_and_short_help():
    from importlib.metadata import version

    result = RUN.invoke(app, ["--version"])
    assert result.exit_code == 0 and result.stdout.strip() == f"laserfold {version('laserfold')}"
    short, long = RUN.invoke(app, ["-h"]), RUN.invoke(app, ["--help"])
    assert short.exit_code == 0 and short.stdout == long.stdout and "plan" in short.stdout
    assert RUN.invoke(app, ["plan", "-h"]).exit_code == 0


@pytest.mark.parametrize("name", ["", *_commands()])
def test_help_shows_words_not_python_types(name):
    result = RUN.invoke(app, [name, "--help"] if name else ["--help"], terminal_width=200)
    assert result.exit_code == 0, result.output
    assert not re.findall(r"<[a-z][^>]*>", result.stdout), result.stdout
    assert "``" not in result.stdout


def test_commands_are_listed_in_workflow_order():
    listed = _commands()
    planned = [n for _, names in WORKFLOW for n in names if n in listed]
    assert listed[: len(planned)] == planned
    assert listed.index("net") < listed.index("plan") < listed.index("run") < listed.index("review")
    text = RUN.invoke(app, ["--help"], terminal_width=200).stdout
    shown = [n for n in re.findall(r"^\W+([a-z][a-z-]*)\s{2,}", text, re.M) if n in listed]
    assert shown == listed


@pytest.mark.parametrize("argv", [["--help"], ["models"], ["plan", "-h"]])
def test_start_up_imports_nothing_heavy(argv):
    # typer 0.29 itself converts option values with pydantic once a command runs
    heavy = tuple(m for m in HEAVY if m != "pydantic" or argv == ["--help"])
    code = (
        "import sys\n"
        f"sys.argv = ['laserfold', *{argv!r}]\n"
        "try:\n    " + ENTRY.replace("; ", "\n    ") + "\n"
        "except SystemExit:\n    pass\n"
        f"print(sorted(m for m in {heavy!r} if m in sys.modules), file=sys.stderr)\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.stderr.strip().splitlines()[-1] == "[]", proc.stderr


def test_net_writes_only_the_drawings_when_no_net_file_is_asked_for(tmp_path):
    svg = tmp_path / "t.svg"
    result = RUN.invoke(app, ["net", "tetrahedron", "--svg", str(svg), "--json"])
    assert result.exit_code == 0, result.output
    data = json.loads(result.stdout)
    assert data["output"] is None and data["written"] == [str(svg)] and svg.stat().st_size > 0
    assert list(tmp_path.iterdir()) == [svg]
    human = RUN.invoke(app, ["net", "tetrahedron", "--dxf", str(tmp_path / "t.dxf")])
    assert human.exit_code == 0 and f"wrote {tmp_path / 't.dxf'}" in human.stdout
    nothing = RUN.invoke(app, ["net", "tetrahedron"])
    assert nothing.exit_code == 2 and "nothing to write" in nothing.stderr


def test_serve_without_a_configuration_refuses():
    result = RUN.invoke(app, ["serve"])
    assert result.exit_code == 2 and "--config" in result.stderr


def test_jobs_and_status_read_a_journal_without_the_daemon(tmp_path):
    journal = Journal(tmp_path / "journal.sqlite3")
    first = journal.create_job("a.json", "{}", 3, dry_run=False, submitted_by=None)
    journal.create_job("b.json", "{}", 5, dry_run=True, submitted_by=None)
    journal.close()
    jobs = RUN.invoke(app, ["jobs", "--state-dir", str(tmp_path), "--json"])
    assert jobs.exit_code == 0, jobs.output
    assert [j["name"] for j in json.loads(jobs.stdout)["jobs"]] == ["a.json", "b.json"]
    status = RUN.invoke(app, ["status", str(first.id), "--state-dir", str(tmp_path), "--json"])
    data = json.loads(status.stdout)
    assert data["running"] is None and data["queued"] == [1, 2] and data["job"]["name"] == "a.json"
    human = RUN.invoke(app, ["jobs", "--state-dir", str(tmp_path)])
    assert "job 2 queued 0/5 b.json" in human.stdout
    missing = RUN.invoke(app, ["jobs", "--state-dir", str(tmp_path / "none")])
    assert missing.exit_code == 2 and "no journal" in missing.stderr
    assert not (tmp_path / "none").exists()
    unknown = RUN.invoke(app, ["status", "9", "--state-dir", str(tmp_path)])
    assert unknown.exit_code == 2 and "no job 9" in unknown.stderr


def test_journald_prefixes_only_on_the_stream_systemd_names(tmp_path, monkeypatch):
    with open(tmp_path / "log", "w") as stream:
        st = os.fstat(stream.fileno())
        monkeypatch.delenv("JOURNAL_STREAM", raising=False)
        assert not under_journald(stream)
        assert log_formatter(stream).format(_record()).endswith("WARNING laserfold.x: hot")
        monkeypatch.setenv("JOURNAL_STREAM", f"{st.st_dev}:{st.st_ino + 1}")
        assert not under_journald(stream)
        monkeypatch.setenv("JOURNAL_STREAM", f"{st.st_dev}:{st.st_ino}")
        assert under_journald(stream)
        assert log_formatter(stream).format(_record()) == "<4>laserfold.x: hot"


def _record():
    import logging

    return logging.LogRecord("laserfold.x", logging.WARNING, __file__, 1, "hot", None, None)


def test_hints_name_commands_that_work_without_the_venv_activated(tmp_path):
    from laserfold.controller.cli_run import resume_hint, view_command

    bindir = Path(sys.executable).parent
    assert view_command(tmp_path / "run.rrd").split()[0] in (
        str(bindir / "rerun"),
        sys.executable,
    )
    hint = resume_hint(7, tmp_path, None)
    assert hint.startswith("resume it with: ") and "run --resume 7 --state-dir" in hint
    assert hint.split()[3] in (str(bindir / "laserfold"), "laserfold")


def test_every_registered_command_has_a_heading():
    placed = {n for _, names in WORKFLOW for n in names}
    assert set(_commands()) <= placed, set(_commands()) - placed
    assert cli_common._ORDER["review"][1] == "After a run"
