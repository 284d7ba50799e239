"""formats.io: atomic writes of single files and of sets of files that belong together."""

from __future__ import annotations

from pathlib import Path

import pytest

from formats.io import atomic_path, atomic_set, sidecar_path
from lbl.errors import FormatError


def _csv_with_sidecar(tmp: Path, text: str) -> None:
    """A writer as formats' CSV writers are: the CSV and its sidecar beside it."""
    tmp.write_text(text)
    sidecar_path(tmp).write_text(f"sidecar of {text}")


def test_a_set_is_renamed_in_place_together_with_a_csv_sidecar(tmp_path: Path) -> None:
    table, pdf = tmp_path / "t.csv", tmp_path / "r.pdf"
    with atomic_set(table, None, pdf) as (t_table, t_none, t_pdf):
        assert t_none is None and t_table is not None and t_pdf is not None
        _csv_with_sidecar(t_table, "new")
        t_pdf.write_text("pdf")
        assert not table.exists() and not pdf.exists()  # nothing visible before the end
    assert table.read_text() == "new" and pdf.read_text() == "pdf"
    assert sidecar_path(table).read_text() == "sidecar of new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.pdf", "t.csv", "t.csv.meta.json"]


def test_a_failing_writer_leaves_every_target_as_it_was(tmp_path: Path) -> None:
    table, pdf = tmp_path / "t.csv", tmp_path / "r.pdf"
    table.write_text("old")
    sidecar_path(table).write_text("old sidecar")
    with pytest.raises(RuntimeError), atomic_set(table, pdf) as (t_table, _t_pdf):
        assert t_table is not None
        _csv_with_sidecar(t_table, "new")
        raise RuntimeError("the report failed")
    assert table.read_text() == "old" and sidecar_path(table).read_text() == "old sidecar"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t.csv", "t.csv.meta.json"]


def test_every_target_is_checked_before_the_work(tmp_path: Path) -> None:
    (tmp_path / "r.pdf").mkdir()
    ran = False
    with (
        pytest.raises(FormatError, match=r"r\.pdf"),
        atomic_set(tmp_path / "t.csv", tmp_path / "r.pdf"),
    ):
        ran = True
    assert not ran


def test_a_writer_that_is_atomic_itself_writes_the_sets_temporary_in_place(
    tmp_path: Path,
) -> None:
    """formats' writers use atomic_path themselves: given a temporary of the set, they write
    it directly (a temporary of a temporary would outlive a kill, named like neither)."""
    pdf = tmp_path / "r.pdf"
    with atomic_set(pdf) as (t_pdf,):
        assert t_pdf is not None
        with atomic_path(t_pdf) as inner:
            assert inner == t_pdf
            inner.write_text("pdf")
        assert [p.name for p in tmp_path.iterdir()] == [t_pdf.name]
    assert [p.name for p in tmp_path.iterdir()] == ["r.pdf"]
