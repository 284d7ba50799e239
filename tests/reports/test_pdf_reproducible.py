"""A report written twice, a second apart, has equal bytes (no clock in the PDF)."""

from __future__ import annotations

import time
from pathlib import Path

from reports.pdf import new_page, pdf_report, save_page


def test_a_report_written_twice_is_byte_identical(tmp_path: Path) -> None:
    for name in ("a.pdf", "b.pdf"):
        with pdf_report(tmp_path / name, title="t", subject="s") as pdf:
            fig = new_page("page")
            fig.add_subplot(111).plot([0, 1], [1, 0])
            save_page(pdf, fig)
        time.sleep(1.1 if name == "a.pdf" else 0.0)
    assert (tmp_path / "a.pdf").read_bytes() == (tmp_path / "b.pdf").read_bytes()
