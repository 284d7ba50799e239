"""Helpers shared by the commands: progress bars, quiet flag, JSON output."""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Callable, Collection, Iterable, Iterator, Mapping
from pathlib import Path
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


class FiniteRange(click.FloatRange):
    """:class:`click.FloatRange` that refuses NaN and ±∞ (every bound lets NaN through: NaN
    compares false), a usage error (exit status 2) naming the option."""

    name = "finite float"

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> Any:
        rv = super().convert(value, param, ctx)
        if not math.isfinite(rv):
            self.fail(f"{value!r} is not a finite number", param, ctx)
        return rv


#: The seed option's type: numpy's generators take seeds ≥ 0.
SEED = click.IntRange(min=0)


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
    from lbl.errors import UsageError

    cfg = load_vehicle_config(path) if path else default_vehicle_config()
    if seed is not None:
        cfg = dataclasses.replace(cfg, seed=seed)
    if sensors:
        wanted = [s.strip() for s in sensors.split(",") if s.strip()]
        unknown = sorted(set(wanted) - set(cfg.sensor_names))
        if unknown:
            raise UsageError(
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


def sidecars(path: Path) -> list[Path]:
    """The files a writer or reader keeps beside ``path``: a CSV's ``.meta.json``."""
    from formats.gis import sidecar_path

    return [sidecar_path(path)] if path.suffix.lower() == ".csv" else []


def check_paths(
    *,
    inputs: Mapping[str, Path | str | None],
    outputs: Mapping[str, Path | str | None],
    folders: Collection[str] = (),
) -> None:
    """Refuse, before any work, outputs that would destroy an input or one another.

    Every output (and a CSV's sidecar) must resolve, after symlinks, to none of the inputs
    (nor to a file inside an input folder, nor be a folder output holding an input) and to no
    other output;
    its location must be writable as :func:`formats.io.check_output` asks (a parent folder that
    exists, no device or FIFO to replace); every input must be a regular file or a folder.

    Args:
        inputs: option name (as the user typed it: ``"DRIVE"``, ``"--map"``) → path.
        outputs: option name → path; None entries (options not given) are skipped.
        folders: the output names that are folders (``ingest -o X.drive``).

    Raises:
        UsageError: an output collides with an input or another output (exit status 2).
        FormatError: an output location cannot be written, or an input is not a regular file
            or folder.
    """
    from formats.io import check_input, check_output
    from lbl.errors import UsageError

    ins: list[tuple[str, Path]] = []
    for name, p in inputs.items():
        if p is None or str(p) == "-":
            continue
        check_input(p)
        for q in (Path(p), *sidecars(Path(p))):
            ins.append((name, q.resolve()))
    outs: list[tuple[str, Path]] = []
    for name, p in outputs.items():
        if p is None or str(p) == "-":
            continue
        check_output(p, directory=name in folders)
        for q in (Path(p), *sidecars(Path(p))):
            outs.append((name, q.resolve()))
    for i, (name, out) in enumerate(outs):
        for in_name, inp in ins:
            inside_input = inp in out.parents and out.exists()  # a file of an input folder
            holds_input = name in folders and out in inp.parents  # a folder replaced whole
            if out == inp or inside_input or holds_input:
                raise UsageError(
                    f"{name} {out} would overwrite the input {in_name} ({inp})",
                    hint="write the output elsewhere",
                )
        for other, out2 in outs[:i]:
            if out == out2 and other != name:
                raise UsageError(f"{name} and {other} are the same file ({out})")
