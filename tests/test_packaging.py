"""Packaging and architecture invariants."""

from __future__ import annotations

import importlib.metadata
import subprocess
import sys
from pathlib import Path

from packaging.requirements import Requirement

import lbl

ROOT = Path(__file__).resolve().parents[1]


def test_installed_top_level_packages_are_exactly_the_four() -> None:
    dist = importlib.metadata.distribution("lbl")
    top = dist.read_text("top_level.txt")
    if top is not None:
        names = set(top.split())
    else:  # pragma: no cover - wheels without top_level.txt
        names = {f.parts[0] for f in dist.files or [] if f.suffix == ".py"}
    assert names == {"lbl", "cli", "formats", "reports"}


def test_setup_cfg_lists_packages_explicitly() -> None:
    text = (ROOT / "setup.cfg").read_text()
    assert "find:" not in text
    for name in ("lbl", "cli", "formats", "reports"):
        assert f"\n    {name}\n" in text
    assert (
        "tests"
        not in text.split("[options]")[1].split("[")[0].split("packages =")[1].split("include")[0]
    )


def test_import_lbl_does_not_import_click_or_matplotlib() -> None:
    code = (
        "import sys, importlib, pkgutil, lbl, lbl.simulation\n"
        "for m in pkgutil.walk_packages(lbl.__path__, 'lbl.'):\n"
        "    importlib.import_module(m.name)\n"
        "banned = ('click', 'matplotlib', 'formats', 'cli', 'reports')\n"
        "bad = [m for m in sys.modules if m.split('.')[0] in banned]\n"
        "print(','.join(bad))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""


def test_version() -> None:
    assert lbl.__version__.count(".") == 2


def _pins() -> dict[str, str]:
    """The exact pins of constraints.txt, by normalised distribution name."""
    pins: dict[str, str] = {}
    for raw in (ROOT / "constraints.txt").read_text().splitlines():
        line = raw.split("#")[0].strip()
        if line:
            name, _, version = line.partition("==")
            assert version, f"constraints.txt: {line!r} is not an exact pin"
            pins[_normalise(name)] = version
    return pins


def _normalise(name: str) -> str:
    return name.lower().replace("_", "-").replace(".", "-")


def test_installed_versions_equal_the_pins() -> None:
    pins = _pins()
    installed = {
        _normalise(d.metadata["Name"]): d.version for d in importlib.metadata.distributions()
    }
    wrong = {n: (installed.get(n), v) for n, v in pins.items() if installed.get(n) != v}
    assert not wrong, f"installed (got, pinned) differ from constraints.txt: {wrong}"


def test_every_declared_dependency_is_pinned() -> None:
    pins = _pins()
    requires = importlib.metadata.requires("lbl") or []
    names = {_normalise(Requirement(r).name) for r in requires}
    assert names <= set(pins), f"not pinned: {sorted(names - set(pins))}"
