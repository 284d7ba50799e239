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
