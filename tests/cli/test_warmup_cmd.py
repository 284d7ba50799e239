"""``lbl warm-up``: runs its pipeline in a scratch folder and stops at the first failing step."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from click.testing import CliRunner

from cli import warmup_cmd
from cli.main import lbl


def test_steps_run_in_a_scratch_folder_that_is_removed(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    seen: list[list[str]] = []
    monkeypatch.setattr("tempfile.tempdir", str(tmp_path))
    steps = (("config", "show", "-o", "{d}/vehicle.xml"), ("config", "check", "{d}/vehicle.xml"))
    monkeypatch.setattr(warmup_cmd, "STEPS", steps)
    real_main = lbl.main

    def spy(args: list[str], **kwargs: Any) -> Any:
        seen.append(list(args))
        return real_main(args=args, **kwargs)

    monkeypatch.setattr(lbl, "main", spy)
    result = CliRunner().invoke(lbl, ["warm-up"])
    assert result.exit_code == 0, result.output
    assert "kernels compiled and cached" in result.stdout
    steps_run = seen[1:]  # the first call is the runner's own `lbl warm-up`
    assert [s[:3] for s in steps_run] == [["-q", "config", "show"], ["-q", "config", "check"]]
    scratch = Path(steps_run[1][-1]).parent
    assert scratch.parent == tmp_path and not scratch.exists()


def test_a_failing_step_stops_with_its_exit_status(monkeypatch: pytest.MonkeyPatch) -> None:
    steps = (("config", "check", "{d}/missing.xml"), ("config", "show"))
    monkeypatch.setattr(warmup_cmd, "STEPS", steps)
    result = CliRunner().invoke(lbl, ["warm-up"])
    assert result.exit_code != 0
    assert "kernels compiled" not in result.stdout


def test_an_unwritable_scratch_place_is_one_line_and_exit_1(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    monkeypatch.setattr("tempfile.tempdir", str(tmp_path / "missing"))
    result = CliRunner().invoke(lbl, ["warm-up"])
    assert result.exit_code == 1
    assert result.stderr.startswith(f"lbl: error: {tmp_path / 'missing'}: cannot create")
    assert "TMPDIR" in result.stderr and "Traceback" not in result.output


def test_the_pipeline_reads_only_files_an_earlier_step_wrote() -> None:
    written: set[str] = set()
    for step in warmup_cmd.STEPS:
        inputs = {a for i, a in enumerate(step) if a.startswith("{d}/") and step[i - 1] != "-o"}
        assert inputs <= written, step
        written |= {a for i, a in enumerate(step) if i and step[i - 1] == "-o"}
