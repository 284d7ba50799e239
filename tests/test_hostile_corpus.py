"""[hostile] 9.: the generated corpus of hostile inputs (``tests/hostile_corpus.py``), every
case in this one process: the exit status, one error line naming the broken file, no
traceback, nothing written at the outputs, no input changed."""

from __future__ import annotations

import hashlib
import os
import shutil
from pathlib import Path

import pytest
from click.testing import CliRunner

from cli.main import lbl
from tests.hostile_corpus import Case, cases, make_good_files, paths

ROOT = Path(__file__).resolve().parents[1]
CASES = cases()


@pytest.fixture(scope="module")
def good(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("good")
    make_good_files(folder, ROOT)
    return folder


def _digest(folder: Path) -> dict[str, str]:
    """sha256 of every regular file under ``folder`` (symlinks: their targets')."""
    out = {}
    for p in sorted(folder.rglob("*")):
        if p.is_file() and not p.is_fifo():
            out[str(p.relative_to(folder))] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def _case_folder(good: Path, where: Path) -> Path:
    """A copy of the good files as symlinks (a case replaces the ones it breaks)."""
    shutil.copytree(good, where, copy_function=os.symlink)
    return where


def test_the_corpus_has_300_cases_or_more() -> None:
    assert len(CASES) >= 300, len(CASES)
    assert len({c.id for c in CASES}) == len(CASES)


@pytest.fixture(scope="module")
def good_digest(good: Path) -> dict[str, str]:
    return _digest(good)


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_hostile_input(case: Case, good: Path, good_digest: dict[str, str], tmp_path: Path) -> None:
    folder = _case_folder(good, tmp_path / "case")
    case.prepare(folder)
    names = paths(folder)
    before = _digest(folder)
    args = [a.format(**names) for a in case.args]
    r = CliRunner().invoke(lbl, args)
    text = r.output
    assert r.exit_code == case.status, f"{args}\n{text}"
    assert "Traceback" not in text
    errors = [line for line in text.splitlines() if "rror" in line]
    assert errors, text
    if case.status == 1:  # lbl's own errors: one line, naming the file
        assert len(errors) == 1 and errors[0].startswith("lbl: error: "), text
    if case.names:
        named = names[case.names]
        assert named in errors[-1] or Path(named).name in errors[-1], text
    assert not [p for p in folder.iterdir() if p.name.startswith(("out", "."))], list(
        folder.iterdir()
    )
    assert _digest(folder) == before  # no input changed
    assert _digest(good) == good_digest  # nor the good files behind the symlinks
