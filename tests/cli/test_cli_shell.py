"""The click group: version, help, the central error handler."""

from __future__ import annotations

import shutil
import subprocess
import sys

import click
import pytest
from click.testing import CliRunner

import lbl as lbl_pkg
from cli.main import lbl
from lbl.errors import InputError


def test_version_and_help() -> None:
    r = CliRunner().invoke(lbl, ["--version"])
    assert r.exit_code == 0 and lbl_pkg.__version__ in r.output
    r = CliRunner().invoke(lbl, ["--help"])
    assert r.exit_code == 0 and "landmark" in r.output


def test_usage_error_exits_2() -> None:
    r = CliRunner().invoke(lbl, ["no-such-command"])
    assert r.exit_code == 2


def test_lbl_error_is_one_line_and_exit_1() -> None:
    @lbl.command("raise-for-test", hidden=True)
    def _boom() -> None:
        raise InputError("stamps go backwards", where="drive/gnss.csv:17", hint="sort the file")

    try:
        r = CliRunner().invoke(lbl, ["raise-for-test"])
    finally:
        lbl.commands.pop("raise-for-test")
    assert r.exit_code == 1
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert lines == ["lbl: error: drive/gnss.csv:17: stamps go backwards (sort the file)"]
    assert "Traceback" not in r.output


def test_every_listed_command_has_help() -> None:
    ctx = click.Context(lbl)
    for name in lbl.list_commands(ctx):
        r = CliRunner().invoke(lbl, [name, "--help"])
        assert r.exit_code == 0, name
        assert len(r.output.splitlines()) > 3, name


@pytest.mark.skipif(
    shutil.which("lbl") is None and sys.prefix == sys.base_prefix, reason="not installed"
)
def test_installed_console_script_runs() -> None:
    exe = shutil.which("lbl") or str(sys.prefix) + "/bin/lbl"
    out = subprocess.run([exe, "--version"], capture_output=True, text=True, check=True)
    assert lbl_pkg.__version__ in out.stdout


def test_progress_in_a_log_is_a_line_per_tenth_and_a_bar_rounds_its_numbers(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """[newcomer] Piped into a log, progress is one line at every further tenth (not a bar
    that vanishes); the numbers are rounded as asked (no 56.400000000000006/83.8)."""
    from cli.common import ProgressBar

    monkeypatch.setenv("LBL_PROGRESS", "log")
    bar = ProgressBar("mapping", "s of drive", decimals=1)
    for k in range(1, 839):
        bar(k * 0.1, 83.8)
    bar.close()
    lines = capsys.readouterr().err.splitlines()
    assert lines[0] == "mapping: 0 % (0.1 of 83.8 s of drive)"
    assert lines[-1] == "mapping: 100 % (83.8 of 83.8 s of drive)"
    assert len(lines) == 11
    monkeypatch.setenv("LBL_PROGRESS", "bar")
    bar = ProgressBar("mapping", "s of drive", decimals=1)
    bar(56.400000000000006, 83.8)
    text = str(bar._bar)
    bar.close()
    assert "56.4/83.8 s of drive" in text and "000000" not in text
    capsys.readouterr()
    monkeypatch.setenv("LBL_PROGRESS", "off")
    bar = ProgressBar("mapping")
    bar(1, 2)
    bar.close()
    assert capsys.readouterr().err == ""
