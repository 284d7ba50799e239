"""Helpers shared by the commands: progress bars, quiet flag, JSON output."""

from __future__ import annotations

import json
import sys
from collections.abc import Iterable, Iterator
from typing import Any, TypeVar

import click
from tqdm import tqdm

T = TypeVar("T")


def is_quiet() -> bool:
    """Whether ``-q`` was given to the ``lbl`` group."""
    ctx = click.get_current_context(silent=True)
    root = ctx.find_root() if ctx else None
    return bool(root and isinstance(root.obj, dict) and root.obj.get("quiet"))


def progress(
    items: Iterable[T], *, total: float | None = None, desc: str = "", unit: str = "it"
) -> Iterator[T]:
    """Wrap an iterable in a progress bar on a terminal (stderr); none when piped or quiet."""
    show = sys.stderr.isatty() and not is_quiet()
    yield from tqdm(items, total=total, desc=desc, unit=unit, disable=not show, leave=False)


def echo(text: str = "") -> None:
    """Print a summary line unless quiet."""
    if not is_quiet():
        click.echo(text)


def echo_json(data: Any) -> None:
    """Print machine-readable output (always, even when quiet)."""
    click.echo(json.dumps(data, indent=2, sort_keys=True, default=str))
