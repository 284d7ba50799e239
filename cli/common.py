"""Helpers shared by the commands: progress bars, quiet flag, JSON output."""

from __future__ import annotations

import json
import sys
from collections.abc import Callable, Iterable, Iterator
from typing import Any, TypeVar

import click
from tqdm import tqdm

T = TypeVar("T")
F = TypeVar("F", bound=Callable[..., Any])

#: :data:`lbl.gnss.GNSS_MODELS` and the default of ``PlmOptions.gnss_model`` (the core is
#: imported lazily, when a command runs; a test checks that they agree).
GNSS_MODELS = ("robust", "none")
DEFAULT_GNSS_MODEL = "robust"
#: The default of ``PlmOptions.resample_min_m`` (same test).
DEFAULT_RESAMPLE_MIN_M = 2.0


def gnss_model_option(command: F) -> F:
    """The ``--gnss-model`` option of the commands that localise."""
    return click.option(
        "--gnss-model",
        type=click.Choice(GNSS_MODELS),
        default=DEFAULT_GNSS_MODEL,
        show_default=True,
        help="How the GNSS enters the particle weights. robust: every fix is tested against "
        "the cloud first (a χ² gate; multipath runs are rejected as runs) and what passes "
        "weighs with a heavy-tailed likelihood, decorrelated so that the fixes of 2τ count "
        "as one. none: not at all (spec §7: GNSS only for the first sampling, the map section "
        "and the recovery particles).",
    )(command)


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


def load_config(path: str | None, *, seed: int | None = None, sensors: str | None = None) -> Any:
    """The vehicle config of ``--config`` (default: the bundled test vehicle), with ``--seed``
    and ``--sensors`` (comma-separated names to enable; all others disabled) applied."""
    import dataclasses

    from formats.vehicle_config import default_vehicle_config, load_vehicle_config
    from lbl.errors import ConfigError

    cfg = load_vehicle_config(path) if path else default_vehicle_config()
    if seed is not None:
        cfg = dataclasses.replace(cfg, seed=seed)
    if sensors:
        wanted = [s.strip() for s in sensors.split(",") if s.strip()]
        unknown = sorted(set(wanted) - set(cfg.sensor_names))
        if unknown:
            raise ConfigError(
                f"--sensors names unknown sensor(s) {unknown}",
                hint=f"known: {', '.join(cfg.sensor_names)}",
            )
        cfg = dataclasses.replace(
            cfg,
            sensors=tuple(dataclasses.replace(s, enabled=s.name in wanted) for s in cfg.sensors),
        )
    return cfg


class DriveTimeBar:
    """A progress bar (tqdm, drive seconds by default) fed with (done, total) callbacks."""

    def __init__(self, desc: str, unit: str = "s") -> None:
        show = sys.stderr.isatty() and not is_quiet()
        self._bar = tqdm(total=None, desc=desc, unit=unit, disable=not show, leave=False)
        self._last = 0.0

    def __call__(self, done: float, total: float) -> None:
        if self._bar.total is None:
            self._bar.total = round(total, 1)
        self._bar.update(max(done - self._last, 0.0))
        self._last = done

    def close(self) -> None:
        """Remove the bar."""
        self._bar.close()
