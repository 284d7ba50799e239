"""Helpers shared by the commands: progress bars, quiet flag, JSON output."""

from __future__ import annotations

import contextlib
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


def echo(text: str = "") -> None:
    """Print a summary line unless quiet."""
    if not is_quiet():
        click.echo(text)


def echo_json(data: Any) -> None:
    """Print machine-readable output (always, even when quiet)."""
    click.echo(json.dumps(data, indent=2, sort_keys=True, default=str))


def load_config(
    path: str | None,
    *,
    seed: int | None = None,
    sensors: str | None = None,
    drives: Iterable[Path | str] = (),
) -> Any:
    """The vehicle config of ``--config``; without one, the config the ``drives`` record
    (found again by its sha256; an error saying to pass ``--config`` if it is nowhere or they
    record different ones), else the bundled test vehicle. ``--seed`` and ``--sensors``
    (comma-separated names to enable; all others disabled) applied."""
    import dataclasses

    from formats.vehicle_config import default_vehicle_config, load_vehicle_config

    recorded = None if path else _recorded_config(list(drives))
    cfg = load_vehicle_config(path) if path else (recorded or default_vehicle_config())
    if seed is not None:
        cfg = dataclasses.replace(cfg, seed=seed)
    return select_sensors(cfg, sensors)


def select_sensors(cfg: Any, sensors: str | None) -> Any:
    """``cfg`` with only the ``--sensors`` (comma-separated names) enabled; unchanged for
    None. A name the config does not know is a usage error."""
    import dataclasses

    from lbl.errors import UsageError

    if not sensors:
        return cfg
    wanted = [s.strip() for s in sensors.split(",") if s.strip()]
    unknown = sorted(set(wanted) - set(cfg.sensor_names))
    if unknown:
        raise UsageError(
            f"--sensors names unknown sensor(s) {', '.join(unknown)}",
            hint=f"known: {', '.join(cfg.sensor_names)}",
        )
    return dataclasses.replace(
        cfg, sensors=tuple(dataclasses.replace(s, enabled=s.name in wanted) for s in cfg.sensors)
    )


def _recorded_config(drives: list[Path | str]) -> Any:
    """The one vehicle config the drives record (None: they record none)."""
    from formats.drive import recorded_config
    from lbl.errors import UsageError

    found = [(d, c) for d in drives if (c := recorded_config(d)) is not None]
    if not found:
        return None
    first, cfg = found[0]
    for d, other in found[1:]:
        if other.sha256 != cfg.sha256:
            raise UsageError(
                f"the drives were recorded with different vehicle configs: {first} with "
                f"{Path(cfg.source).name}, {d} with {Path(other.source).name}",
                hint="pass --config FILE",
            )
    if not is_quiet():
        where = first if len(drives) == 1 else f"{len(found)} drives"
        click.echo(f"vehicle config: {Path(cfg.source).name} (recorded in {where})", err=True)
    return cfg


def kernels_cached() -> bool:
    """Whether numba has cached machine code of the kernels (``lbl/kernels.py``) that is not
    older than their source: where numba keeps it (``lbl/__pycache__``, or under
    ``NUMBA_CACHE_DIR``)."""
    import os

    import lbl

    src = Path(lbl.__file__).parent / "kernels.py"
    mtime = src.stat().st_mtime
    places = [src.parent / "__pycache__"]
    if os.environ.get("NUMBA_CACHE_DIR"):
        places.append(Path(os.environ["NUMBA_CACHE_DIR"]))
    return any(
        f.stat().st_mtime >= mtime for d in places if d.is_dir() for f in d.rglob("kernels.*.nbi")
    )


def compile_notice() -> None:
    """One line on stderr before work that compiles the kernels on their first use after an
    installation (minutes without a word otherwise); nothing once they are cached, or quiet."""
    if not is_quiet() and not kernels_cached():
        click.echo(
            "lbl: first use since the installation: compiling the numba kernels (about 3 "
            "minutes on 2 cores, once; `lbl warm-up` does it ahead of time)",
            err=True,
        )


def progress_mode() -> str:
    """How progress is shown — ``bar``, ``log`` or ``off`` — from ``LBL_PROGRESS``: ``auto``
    (the default, and for any other value: a bar if stderr is a terminal, else lines), ``bar``,
    ``log`` or ``off``; ``off`` when quiet."""
    import os

    mode = os.environ.get("LBL_PROGRESS", "auto").strip().lower()
    if is_quiet() or mode == "off":
        return "off"
    if mode in ("bar", "log"):
        return mode
    return "bar" if sys.stderr.isatty() else "log"


class ProgressBar:
    """Progress of long work, fed with ``(done, total)`` callbacks: a bar on a terminal
    (stderr), a line at every further tenth in a log (stderr redirected: a CI log, ``nohup``),
    nothing when quiet (:func:`progress_mode`, ``LBL_PROGRESS``). Numbers are shown with
    ``decimals`` decimals (drive seconds: 1).

    Args:
        desc: what is being done ("mapping").
        unit: what ``done`` counts ("s of drive", "messages").
        decimals: decimals of the counts shown.
    """

    def __init__(self, desc: str, unit: str = "", *, decimals: int = 0) -> None:
        self.desc, self.unit, self._decimals = desc, unit, decimals
        mode = progress_mode()
        self._quiet, self._tty = mode == "off", mode == "bar"
        self._bar: Any = None
        self._tenth = -1
        self._done = 0.0

    def __call__(self, done: float, total: float) -> None:
        if self._quiet:
            return
        if self._tty:
            self._update_bar(done, total)
        elif total > 0:
            tenth = min(int(10 * done / total), 10)
            if tenth > self._tenth:
                self._tenth = tenth
                d = self._decimals
                click.echo(
                    f"{self.desc}: {10 * tenth} % ({done:.{d}f} of {total:.{d}f} {self.unit})",
                    err=True,
                )
        self._done = done

    def _update_bar(self, done: float, total: float) -> None:
        if self._bar is None:
            d = self._decimals
            fmt = f"{{desc}}: {{percentage:3.0f}}%|{{bar}}| {{n:.{d}f}}/{{total:.{d}f}} "
            fmt += f"{self.unit} [{{elapsed}}<{{remaining}}]"
            self._bar = tqdm(total=total, desc=self.desc, bar_format=fmt, leave=False)
        if total != self._bar.total:
            self._bar.total = total
        self._bar.update(done - self._done)

    def describe(self, desc: str) -> None:
        """Change what the bar says is being done (a new stage)."""
        self.desc = desc
        if self._bar is not None:
            self._bar.set_description(desc)

    def close(self) -> None:
        """Remove the bar (a log keeps its lines)."""
        if self._bar is not None:
            self._bar.close()
            self._bar = None


def DriveTimeBar(desc: str) -> ProgressBar:  # noqa: N802 - reads as the class it makes
    """A :class:`ProgressBar` over seconds of drive."""
    return ProgressBar(desc, "s of drive", decimals=1)


def sidecars(path: Path) -> list[Path]:
    """The files a writer or reader keeps beside ``path``: a CSV's ``.meta.json``."""
    from formats.io import sidecar_path

    return [sidecar_path(path)] if path.suffix.lower() == ".csv" else []


def written(*paths: Path | str | None) -> list[str]:
    """The files a command wrote: ``paths`` that exist, each with its sidecars (a CSV's
    ``.meta.json``), in order; for the ``"written"`` list of ``--json`` and :func:`echo_written`."""
    out: list[str] = []
    for p in paths:
        if p is None:
            continue
        for f in (Path(p), *sidecars(Path(p))):
            if f.exists() and str(f) not in out:
                out.append(str(f))
    return out


def echo_written(files: Collection[str]) -> None:
    """Print one line naming every file the command wrote (``files``: :func:`written`)."""
    if files:
        echo("wrote " + ", ".join(files))


def _checked_outputs(
    outputs: Mapping[str, Path | str | None], folders: Collection[str]
) -> list[tuple[str, Path]]:
    """(option name, resolved path) of every output and its sidecars, each location checked
    (:func:`formats.io.check_output`): a FIFO or a folder where a sidecar goes is refused
    up front too, not after the work."""
    from formats.io import check_output

    outs: list[tuple[str, Path]] = []
    for name, p in outputs.items():
        if p is None or str(p) == "-":
            continue
        check_output(p, directory=name in folders)
        for side in sidecars(Path(p)):
            check_output(side)
        for q in (Path(p), *sidecars(Path(p))):
            outs.append((name, q.resolve()))
    return outs


#: The file type every output option of this name takes (``check_paths``' default).
OUTPUT_SUFFIXES: dict[str, tuple[str, ...]] = {"--report": (".pdf",), "--tracks": (".parquet",)}


def check_suffix(name: str, path: Path | str | None, suffixes: Collection[str]) -> None:
    """A usage error unless ``path`` (option ``name``) ends in one of ``suffixes``."""
    from lbl.errors import UsageError

    if path is None or str(path) == "-":
        return
    if Path(path).suffix.lower() not in suffixes:
        got = Path(path).suffix or "no extension"
        raise UsageError(
            f"{name} {path}: {got} is not a {'/'.join(s.lstrip('.') for s in suffixes)} name",
            hint=f"name it …{'/'.join(suffixes)}",
        )


def check_paths(
    *,
    inputs: Mapping[str, Path | str | None],
    outputs: Mapping[str, Path | str | None],
    folders: Collection[str] = (),
    suffixes: Mapping[str, Collection[str]] | None = None,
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
        suffixes: option name → the extensions its file must have (besides
            :data:`OUTPUT_SUFFIXES`: a report is a PDF, a track stream Parquet).

    Raises:
        UsageError: an output collides with an input or another output (exit status 2).
        FormatError: an output location cannot be written, or an input is not a regular file
            or folder.
    """
    from formats.io import check_input
    from lbl.errors import UsageError

    ins: list[tuple[str, Path]] = []
    for name, p in inputs.items():
        if p is None or str(p) == "-":
            continue
        check_input(p)
        for q in (Path(p), *sidecars(Path(p))):
            ins.append((name, q.resolve()))
    outs = _checked_outputs(outputs, folders)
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
    for name, p in outputs.items():  # after the collisions: those say more
        wanted = {**OUTPUT_SUFFIXES, **(suffixes or {})}.get(name)
        if wanted:
            check_suffix(name, p, wanted)


def dask_options(f: F) -> F:
    """``--scheduler`` and ``--workers``: where the tasks of ``lbl fov-opt``, ``lbl map DRIVE…``
    and ``lbl update`` run (:func:`dask_client_for`)."""
    f = click.option(
        "--workers",
        type=click.IntRange(min=0),
        help="Local worker processes (default: the cores; 0 = serial, no Dask); with "
        "--scheduler, wait for that many workers.",
    )(f)
    return click.option(
        "--scheduler",
        help="Address of a running Dask scheduler (tcp://host:8786); default: a local cluster.",
    )(f)


@contextlib.contextmanager
def dask_client_for(
    scheduler: str | None, workers: int | None, *, tasks: int | None = None
) -> Iterator[Any]:
    """The client of :func:`dask_options`: None (run serially here) for ``--workers 0`` without
    a scheduler or for a single task; else a :class:`cli.fovopt_engine.LazyClient`, started only
    when a task has to run, with no more local workers than tasks."""
    if not scheduler and (workers == 0 or (tasks is not None and tasks <= 1)):
        yield None
        return
    from cli.fovopt_engine import LazyClient

    if not scheduler and tasks is not None:
        import os

        workers = min(workers or os.cpu_count() or 1, tasks)
    with LazyClient(scheduler, workers) as client:
        yield client
