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

#: :data:`lbl.plm.GNSS_MODELS` and the default of ``PlmOptions.gnss_model`` (the core is imported
#: lazily, when a command runs; a test checks that they agree).
GNSS_MODELS = ("offset", "bias")
DEFAULT_GNSS_MODEL = "bias"
#: The defaults of ``PlmOptions.resample_min_m`` and ``gnss_bias_hold_s`` (same test).
DEFAULT_RESAMPLE_MIN_M = 2.0
DEFAULT_GNSS_BIAS_HOLD_S = 30.0


def gnss_model_option(command: F) -> F:
    """The ``--gnss-model`` option of the commands that localise."""
    return click.option(
        "--gnss-model",
        type=click.Choice(GNSS_MODELS),
        default=DEFAULT_GNSS_MODEL,
        show_default=True,
        help="GNSS error model of the particle weights. bias: a Gauss–Markov bias (30 s) per "
        "particle, so a fix tells how far the car moved and a jump is rejected, while landmarks "
        "fixed the pose within --gnss-bias-hold (else as offset). offset: independent fixes, "
        "less one offset learnt while landmarks fix the pose (docs/acceptance.md).",
    )(command)


def gnss_bias_hold_option(command: F) -> F:
    """The ``--gnss-bias-hold`` option of ``lbl localise``."""
    return click.option(
        "--gnss-bias-hold",
        "gnss_bias_hold_s",
        type=click.FloatRange(min=0.0, min_open=True),
        default=DEFAULT_GNSS_BIAS_HOLD_S,
        show_default=True,
        help="Seconds after the last landmarks for which the bias model holds; without "
        "landmarks the odometry drifts as much as the GNSS bias, so the fixes are then weighed "
        "as independent. 'inf': always the bias model, also before the first landmark.",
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
