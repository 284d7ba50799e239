"""The execution layer of ``lbl fov-opt``: tasks, the Dask cluster, the checkpoint.

One task is one localisation run: (drive, FOV) → μ and σ (``lbl.fovopt.score_run``). Tasks
carry file paths, not data: every worker reads the drive and the map itself (and keeps them in
a small per-process cache), so the data must be readable by the workers under the same paths.
A drive that has not been noised is noised on the worker, deterministically from the run's seed
and the drive's index, so every worker makes the same noised drive.

Each task's generator derives from (seed, stage, drive index, stream index) alone
(:func:`lbl.fovopt.task_rng`), so a serial run, a run on any number of Dask workers and a
resumed run give identical results. The streams are common random numbers: every grid point of
one drive uses the same stream, and every FOV of one held-out drive uses the same stream per
evaluation seed, so differences between FOVs are the FOVs', not the random numbers'. Finished
runs are appended to a JSON-lines checkpoint next to the result as they complete; a later run
with the same inputs skips them.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import logging
import math
import os
import time
import uuid
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from formats.io import atomic_path
from lbl import __version__
from lbl.config import VehicleConfig, polygon_signed_area
from lbl.drive import Drive
from lbl.errors import ConfigError, FormatError, LblError
from lbl.fovopt import (
    STAGE_EVAL,
    STAGE_GRID,
    STAGE_NOISE,
    STANDARD,
    CategoryFov,
    DriveSurface,
    FovGrid,
    FovOptResult,
    FovParams,
    GridPoint,
    HeldOutRun,
    RunScore,
    TrapezoidGeometry,
    category_fovs,
    drive_surface,
    held_out_table,
    score_run,
    task_rng,
)
from lbl.frames import FloatArray
from lbl.landmarks import LandmarkMap
from lbl.noising import NoiseParams, noise_drive
from lbl.plm import PlmOptions

log = logging.getLogger("lbl")

CHECKPOINT_FORMAT = "lbl.fovopt.checkpoint"
CHECKPOINT_VERSION = 1
STAGES = {"grid": STAGE_GRID, "eval": STAGE_EVAL}

__all__ = [
    "TIMING_FIELDS",
    "WORKER_ENV",
    "Checkpoint",
    "DriveInput",
    "Experiment",
    "LazyClient",
    "RunContext",
    "Task",
    "checkpoint_path",
    "dask_client",
    "execute_task",
    "load_drive",
    "record_of",
    "result_document",
    "run_experiment",
    "run_header",
    "run_tasks",
    "score_of",
    "submit_all",
    "write_result",
]


# --------------------------------------------------------------------------------------------
# What a task is


@dataclass(frozen=True)
class DriveInput:
    """One input drive, as the workers find it.

    Attributes:
        index: position among the inputs (the seeds derive from it).
        path: the ``NAME.drive`` folder, as the workers can read it.
        drive_id: the drive's id.
        weather: its category.
        fingerprint: sha256 of its manifest (identifies the content).
        noise: noising parameters, None if the drive is already noised (used as it is).
    """

    index: int
    path: str
    drive_id: str
    weather: str
    fingerprint: str
    noise: NoiseParams | None


@dataclass(frozen=True, eq=False)
class RunContext:
    """What every task of one run shares (sent to each worker once).

    Attributes:
        map_path: the map file, as the workers can read it.
        map_sha256: its hash.
        config: the vehicle config with only the camera enabled.
        camera: the sensor whose FOV changes.
        seed: the run's seed.
        n_bins: bins of the fluctuation.
        gnss_model: the GNSS error model of every localisation (:class:`PlmOptions`).
    """

    map_path: str
    map_sha256: str
    config: VehicleConfig
    camera: str
    seed: int
    n_bins: int
    gnss_model: str = PlmOptions().gnss_model


@dataclass(frozen=True)
class Task:
    """One localisation run.

    Attributes:
        stage: ``grid`` (a grid point of a training drive) or ``eval`` (a held-out drive with
            an optimised or the standard FOV).
        drive: the drive.
        index: the grid index (grid) or the FOV's column (eval).
        label: the FOV's name (eval) or "" (grid).
        params: the trapezoid's parameter set.
        fov_vrf: its polygon, ((x, y), …) in VRF, metres.
        repeat: the evaluation seed (eval; 0 … eval_seeds − 1); always 0 for grid runs.
    """

    stage: str
    drive: DriveInput
    index: int
    label: str
    params: FovParams
    fov_vrf: tuple[tuple[float, float], ...]
    repeat: int = 0

    @property
    def key(self) -> str:
        """Unique name of the task within a run: ``stage/drive index/index`` (and
        ``/repeat`` for the evaluation seeds after the first)."""
        base = f"{self.stage}/{self.drive.index}/{self.index}"
        return f"{base}/{self.repeat}" if self.repeat else base

    @property
    def stream(self) -> tuple[int, int, int]:
        """(stage, drive index, stream index) of the task's random numbers (:func:`task_rng`).

        Common random numbers: every grid point of one drive uses the same stream (index 0), so
        the μ surface of a drive compares FOVs under the same particle-filter draws rather than
        the luck of a stream per point. The held-out runs of one drive share one stream per
        evaluation seed (index = the seed's number) whatever the FOV: a paired comparison, as
        the dissertation re-seeds every run alike (App. D.6).
        """
        return (STAGES[self.stage], self.drive.index, self.repeat if self.stage == "eval" else 0)

    def matches(self, record: Mapping[str, Any]) -> bool:
        """Whether a checkpoint record is the result of exactly this task."""
        try:
            same_fov = np.allclose(
                np.asarray(record["fov_vrf"], dtype=np.float64),
                np.asarray(self.fov_vrf, dtype=np.float64),
                rtol=0.0,
                atol=1e-9,
            )
            return bool(
                record["key"] == self.key
                and record["drive_fingerprint"] == self.drive.fingerprint
                and record["label"] == self.label
                and tuple(record["stream"]) == self.stream
                and same_fov
            )
        except (KeyError, TypeError, ValueError):
            return False


def _round(v: float) -> float | None:
    return None if not math.isfinite(v) else float(v)


#: Record fields that say how long a run took, not what it computed.
TIMING_FIELDS = ("seconds", "cpu_seconds")


def record_of(
    task: Task, score: RunScore, seconds: float, cpu_seconds: float = math.nan
) -> dict[str, Any]:
    """A finished task as a JSON-ready checkpoint record (``seconds`` = wall time of the run,
    ``cpu_seconds`` = CPU time of the thread that ran it)."""
    return {
        "key": task.key,
        "stage": task.stage,
        "drive_index": task.drive.index,
        "drive_id": task.drive.drive_id,
        "drive_fingerprint": task.drive.fingerprint,
        "weather": task.drive.weather,
        "index": task.index,
        "repeat": task.repeat,
        "stream": list(task.stream),
        "label": task.label,
        "h_trap_m": task.params.h_trap_m,
        "w_m": task.params.w_m,
        "fov_vrf": [list(p) for p in task.fov_vrf],
        "mu_m": _round(score.mu_m),
        "sigma_m": _round(score.sigma_m),
        "n_outputs": score.n_outputs,
        "bin_means_m": [_round(v) for v in score.bin_means_m],
        "failure": score.failure,
        "seconds": round(seconds, 3),
        "cpu_seconds": _round(round(cpu_seconds, 3)),
    }


def score_of(record: Mapping[str, Any]) -> RunScore:
    """The score held by a checkpoint record."""

    def num(v: Any) -> float:
        return math.nan if v is None else float(v)

    return RunScore(
        num(record["mu_m"]),
        num(record["sigma_m"]),
        int(record["n_outputs"]),
        tuple(num(v) for v in record.get("bin_means_m", [])),
        str(record.get("failure", "")),
    )


# --------------------------------------------------------------------------------------------
# Running one task (on a worker)


@functools.lru_cache(maxsize=2)
def _read_map(path: str, sha256: str) -> LandmarkMap:
    from formats.maps import read_map

    return read_map(path)


@functools.lru_cache(maxsize=16)
def _read_drive(
    path: str, fingerprint: str, noise: NoiseParams | None, seed: int, index: int
) -> Drive:
    from formats.drive import read_drive

    drive = read_drive(path)
    if noise is None:
        return drive
    return noise_drive(drive, noise, task_rng(seed, STAGE_NOISE, index))


def load_drive(drive: DriveInput, seed: int) -> Drive:
    """The drive a task localises: as read, or noised from (seed, drive index) (spec §12)."""
    return _read_drive(drive.path, drive.fingerprint, drive.noise, seed, drive.index)


def execute_task(task: Task, ctx: RunContext) -> dict[str, Any]:
    """Run one task and return its checkpoint record (this runs on the workers).

    A run that cannot localise (a :class:`~lbl.errors.LocalisationError`) is a result too: a
    record without μ that names the reason; it is never kept. Unreadable inputs raise (and stop
    the run with that one-line error).
    """
    start, cpu = time.perf_counter(), time.thread_time()
    drive = load_drive(task.drive, ctx.seed)
    lmap = _read_map(ctx.map_path, ctx.map_sha256)
    rng = task_rng(ctx.seed, *task.stream)
    fov = np.asarray(task.fov_vrf, dtype=np.float64)
    options = PlmOptions(gnss_model=ctx.gnss_model)
    score = score_run(
        drive, lmap, ctx.config, fov, rng=rng, camera=ctx.camera, n_bins=ctx.n_bins, options=options
    )
    return record_of(task, score, time.perf_counter() - start, time.thread_time() - cpu)


# --------------------------------------------------------------------------------------------
# The checkpoint


def checkpoint_path(result: Path) -> Path:
    """The checkpoint file of a result: ``RESULT.checkpoint.jsonl`` beside it."""
    return result.with_name(result.name + ".checkpoint.jsonl")


class Checkpoint:
    """Finished runs in a JSON-lines file: a header line, then one record per line.

    Each record is appended (and flushed to disk) as soon as its run finishes, so an
    interrupted run loses at most the runs in flight. A half-written last line (the process was
    killed while writing) is ignored on reading.
    """

    def __init__(self, path: Path, header: Mapping[str, Any], records: dict[str, dict[str, Any]]):
        self.path = path
        self.header = dict(header)
        self.records = records

    @classmethod
    def open(cls, path: Path, header: Mapping[str, Any], *, restart: bool = False) -> Checkpoint:
        """Open (or start) the checkpoint of a run described by ``header``.

        Raises:
            ConfigError: the file belongs to another run (other map, config, seed, noise).
            FormatError: the file is not a checkpoint.
        """
        want = {"format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION, **header}
        if restart or not path.exists():
            return cls._start(path, want)
        records: dict[str, dict[str, Any]] = {}
        try:
            lines = path.read_text(encoding="utf-8").splitlines()
        except (OSError, UnicodeDecodeError) as exc:
            raise FormatError(f"cannot read checkpoint: {exc}", where=str(path)) from None
        if not lines:
            return cls._start(path, want)
        try:
            got = json.loads(lines[0])
        except json.JSONDecodeError:
            got = None
        if not isinstance(got, dict) or got.get("format") != CHECKPOINT_FORMAT:
            raise FormatError(
                "not an lbl fov-opt checkpoint", where=f"{path}:1", hint="delete it or --restart"
            )
        diff = sorted(k for k in set(want) | set(got) if want.get(k) != got.get(k))
        if diff:
            raise ConfigError(
                f"checkpoint belongs to another run (different {', '.join(diff)})",
                where=f"{path}:1",
                hint="use another -o, delete the checkpoint, or pass --restart",
            )
        cut = False
        for n, line in enumerate(lines[1:], start=2):
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                if n == len(lines):  # the last line, cut short by an interruption
                    log.warning("%s:%d: ignoring a half-written record", path, n)
                    cut = True
                    continue
                raise FormatError("damaged checkpoint record", where=f"{path}:{n}") from None
            if not isinstance(rec, dict) or "key" not in rec:
                raise FormatError("damaged checkpoint record", where=f"{path}:{n}")
            records[str(rec["key"])] = rec
        checkpoint = cls(path, want, records)
        if cut:  # rewrite without the broken line, so that new records follow a whole one
            checkpoint._rewrite()
        return checkpoint

    def _rewrite(self) -> None:
        lines = [json.dumps(self.header, sort_keys=True)]
        lines += [json.dumps(r, sort_keys=True) for r in self.records.values()]
        with atomic_path(self.path) as tmp:
            tmp.write_text("\n".join(lines) + "\n", encoding="utf-8")

    @classmethod
    def _start(cls, path: Path, header: Mapping[str, Any]) -> Checkpoint:
        try:
            path.write_text(json.dumps(header, sort_keys=True) + "\n", encoding="utf-8")
        except OSError as exc:
            raise FormatError(f"cannot write checkpoint: {exc.strerror}", where=str(path)) from None
        return cls(path, header, {})

    def add(self, record: Mapping[str, Any]) -> None:
        """Append one finished run (flushed to disk before returning)."""
        line = json.dumps(record, sort_keys=True)
        with self.path.open("a", encoding="utf-8") as fh:
            fh.write(line + "\n")
            fh.flush()
            os.fsync(fh.fileno())
        self.records[str(record["key"])] = dict(record)

    def done(self, task: Task) -> dict[str, Any] | None:
        """The record of a task if it finished before (with the same inputs)."""
        rec = self.records.get(task.key)
        return rec if rec is not None and task.matches(rec) else None


def run_header(ctx: RunContext, config_xml: bytes, noise: NoiseParams) -> dict[str, Any]:
    """What identifies a run for its checkpoint: map, config, GNSS model, seed, camera, bins,
    noise."""
    return {
        "map_sha256": ctx.map_sha256,
        "config_sha256": hashlib.sha256(config_xml).hexdigest(),
        "gnss_model": ctx.gnss_model,
        "seed": ctx.seed,
        "camera": ctx.camera,
        "n_bins": ctx.n_bins,
        "noise": {
            "sigma_long_m": noise.sigma_long_m,
            "sigma_lat_m": noise.sigma_lat_m,
            "sigma_heading_deg": noise.sigma_heading_deg,
            "interval": noise.interval,
        },
    }


# --------------------------------------------------------------------------------------------
# Running many tasks


TaskFn = Callable[[Task, RunContext], dict[str, Any]]
#: ``on_done(finished, total)`` after every finished task (a progress bar).
OnDone = Callable[[int, int], None]


def run_tasks(
    tasks: Sequence[Task],
    ctx: RunContext,
    checkpoint: Checkpoint,
    *,
    client: Any | None = None,
    on_done: OnDone | None = None,
    task_fn: TaskFn = execute_task,
) -> dict[str, dict[str, Any]]:
    """Run every task not in the checkpoint; return the records of all of them.

    Args:
        tasks: the tasks (unique keys).
        ctx: what they share.
        checkpoint: finished runs; each new one is appended as it finishes.
        client: a ``dask.distributed.Client`` (or a :class:`LazyClient`) to run on, or None
            to run serially in this process.
        on_done: progress callback.
        task_fn: the function a task runs (:func:`execute_task`; tests count calls with it).

    Returns:
        ``{task key: record}`` for every task.
    """
    keys = [t.key for t in tasks]
    if len(set(keys)) != len(keys):
        raise LblError("fov-opt: two tasks with the same key")
    out: dict[str, dict[str, Any]] = {}
    todo: list[Task] = []
    for t in tasks:
        rec = checkpoint.done(t)
        if rec is None:
            todo.append(t)
        else:
            out[t.key] = rec
    total = len(tasks)
    if on_done is not None:
        on_done(len(out), total)
    if isinstance(client, LazyClient):
        client = client.get() if todo else None
    results = (
        _serial(todo, ctx, task_fn) if client is None else _on_dask(todo, ctx, client, task_fn)
    )
    for rec in results:
        checkpoint.add(rec)
        out[str(rec["key"])] = rec
        if on_done is not None:
            on_done(len(out), total)
    return {k: out[k] for k in keys}


def _serial(tasks: Sequence[Task], ctx: RunContext, task_fn: TaskFn) -> Iterator[dict[str, Any]]:
    for t in tasks:
        yield task_fn(t, ctx)


def _on_dask(
    tasks: Sequence[Task], ctx: RunContext, client: Any, task_fn: TaskFn
) -> Iterator[dict[str, Any]]:
    """Submit every task; yield the records in completion order."""
    yield from submit_all(client, task_fn, tasks, ctx, key=lambda t: f"fovopt-{t.key}")


def submit_all(
    client: Any,
    fn: Callable[[Any, Any], Any],
    tasks: Sequence[Any],
    shared: Any,
    *,
    key: Callable[[Any], str],
) -> Iterator[Any]:
    """``fn(task, shared)`` for every task on Dask — ``shared`` sent to every worker once —
    yielded in completion order (dask ``as_completed``); what is left is cancelled when the
    caller stops (an error, Ctrl-C). ``key`` names a task (a run token is added)."""
    from distributed import as_completed

    if not tasks:
        return
    sent = client.scatter(shared, broadcast=True, hash=False)
    token = uuid.uuid4().hex[:8]
    futures = [client.submit(fn, t, sent, key=f"{key(t)}-{token}", pure=False) for t in tasks]
    try:
        for fut in as_completed(futures):  # type: ignore[no-untyped-call]
            result = fut.result()
            fut.release()
            yield result
    finally:
        client.cancel(futures)


# --------------------------------------------------------------------------------------------
# The cluster


#: Environment of local worker processes: one thread each and no BLAS/OpenMP thread pools, so
#: N workers use N cores, not N × the BLAS threads (set before the worker starts); and no
#: statistical profiler, which samples the task's stack every 10 ms under the GIL and made a
#: TFM task 1.3× slower than the same work in a plain process (a 3 km drive: 3.2 s against
#: 2.4 s; 2.5 s without it).
WORKER_ENV = {
    "OMP_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "NUMEXPR_NUM_THREADS": "1",
    "VECLIB_MAXIMUM_THREADS": "1",
    "DASK_DISTRIBUTED__WORKER__PROFILE__ENABLED": "False",
}


@contextlib.contextmanager
def dask_client(
    scheduler: str | None, workers: int | None, *, processes: bool = True
) -> Iterator[Any]:
    """A Dask client: on an existing cluster, or on a local cluster of this machine's cores.

    Args:
        scheduler: address of a running ``dask scheduler`` (``tcp://host:8786``); None starts a
            ``LocalCluster``.
        workers: local worker processes (default: the machine's cores; one thread each, BLAS
            and OpenMP pools limited to one thread by :data:`WORKER_ENV`); with ``scheduler``,
            wait until that many workers have joined.
        processes: local workers as processes (True) or threads in this process.

    Raises:
        ConfigError: the scheduler cannot be reached, or not enough workers join in time.
    """
    from distributed import Client, LocalCluster

    quiet = max(logging.getLogger().getEffectiveLevel(), logging.WARNING)
    for name in ("distributed", "dask", "bokeh", "tornado"):
        logging.getLogger(name).setLevel(quiet)
    # "worker process still alive after 4 s, killing" at shutdown is routine, not a warning
    logging.getLogger("distributed.nanny").setLevel(max(quiet, logging.ERROR))
    if scheduler:
        try:
            client = Client(scheduler, timeout="20s")  # type: ignore[no-untyped-call]
        except (OSError, TimeoutError) as exc:
            raise ConfigError(
                f"cannot reach the Dask scheduler {scheduler}: {exc}",
                hint="start one with `dask scheduler` and workers with `dask worker ADDRESS`",
            ) from None
        try:
            if workers:
                try:
                    client.wait_for_workers(workers, timeout=120)
                except TimeoutError:
                    raise ConfigError(
                        f"fewer than {workers} workers joined {scheduler} within 120 s"
                    ) from None
            yield client
        finally:
            client.close()  # type: ignore[no-untyped-call]
        return
    n = workers or os.cpu_count() or 1
    extra: dict[str, Any] = {"env": dict(WORKER_ENV)} if processes else {}
    with (
        LocalCluster(  # type: ignore[no-untyped-call]
            n_workers=n,
            threads_per_worker=1,
            processes=processes,
            dashboard_address=":0",  # a free port: never clash with another cluster
            silence_logs=quiet,
            **extra,
        ) as cluster,
        Client(cluster) as client,  # type: ignore[no-untyped-call]
    ):
        yield client


# --------------------------------------------------------------------------------------------
# The experiment: grid search on the training drives, then the held-out table


@dataclass(frozen=True, eq=False)
class Experiment:
    """Everything that defines one optimisation run.

    Attributes:
        drives: every input drive, in input order.
        train: indices of the training drives.
        held_out: indices of the held-out drives.
        ctx: what every task shares.
        grid: the search grid.
        geometry: the fixed part of the trapezoid.
        standard_fov_vrf: (4, 2) the configured FOV.
        eval_seeds: evaluation seeds per held-out drive and FOV (the table averages over them).
    """

    drives: tuple[DriveInput, ...]
    train: tuple[int, ...]
    held_out: tuple[int, ...]
    ctx: RunContext
    grid: FovGrid
    geometry: TrapezoidGeometry
    standard_fov_vrf: FloatArray
    eval_seeds: int = 1

    def __post_init__(self) -> None:
        if self.eval_seeds < 1:
            raise ConfigError(f"--eval-seeds {self.eval_seeds} must be ≥ 1")

    @property
    def standard(self) -> FovParams:
        """The configured FOV's parameter set."""
        return self.geometry.params_of(self.standard_fov_vrf)

    def grid_tasks(self) -> list[Task]:
        """One task per (training drive, valid grid point), drive-major."""
        points = self.grid.valid_points(self.geometry)
        out = []
        for i in self.train:
            for p in points:
                poly = self.geometry.polygon(p.params)
                assert poly is not None
                out.append(Task("grid", self.drives[i], p.index, "", p.params, _poly(poly)))
        return out

    def eval_tasks(self, categories: Sequence[CategoryFov]) -> list[Task]:
        """One task per (held-out drive, evaluation seed, FOV): each category's FOV, then the
        standard one; seed-major within a drive."""
        fovs = [(c.weather, c.params, c.fov_vrf) for c in categories]
        fovs.append((STANDARD, self.standard, self.standard_fov_vrf))
        out = []
        for i in self.held_out:
            for r in range(self.eval_seeds):
                for col, (name, params, poly) in enumerate(fovs):
                    out.append(Task("eval", self.drives[i], col, name, params, _poly(poly), r))
        return out


def _poly(p: FloatArray) -> tuple[tuple[float, float], ...]:
    return tuple((float(x), float(y)) for x, y in np.asarray(p, dtype=np.float64))


#: ``progress(stage)`` gives the callback of one stage's progress bar (``grid`` or ``eval``).
Progress = Callable[[str], OnDone | None]


def run_experiment(
    exp: Experiment,
    checkpoint: Checkpoint,
    *,
    client: Any | None = None,
    progress: Progress | None = None,
    task_fn: TaskFn = execute_task,
) -> tuple[FovOptResult, dict[str, dict[str, Any]]]:
    """Grid search on the training drives, the categories' FOVs, then the held-out runs.

    Args:
        exp: the experiment.
        checkpoint: finished runs (skipped) and where new ones go.
        client: a Dask client, or None for a serial run in this process.
        progress: progress-bar factory.
        task_fn: the function a task runs.

    Returns:
        The result and every run's record (``{task key: record}``).

    Raises:
        LblError: every run of a drive failed, or the grid has no valid trapezoid.
    """
    tasks = exp.grid_tasks()
    if not tasks:
        raise ConfigError(
            f"the grid {exp.grid.spec()} holds no valid (non-self-crossing) trapezoid"
        )
    bar = progress("grid") if progress else None
    records = run_tasks(tasks, exp.ctx, checkpoint, client=client, on_done=bar, task_fn=task_fn)
    surfaces = []
    for i in exp.train:
        mine = [t for t in tasks if t.drive.index == i]
        d = exp.drives[i]
        surfaces.append(
            drive_surface(
                d.drive_id,
                d.weather,
                [GridPoint(t.index, t.params) for t in mine],
                [score_of(records[t.key]) for t in mine],
            )
        )
    categories = category_fovs(surfaces, exp.geometry)
    held: list[HeldOutRun] = []
    table = None
    if exp.held_out:
        etasks = exp.eval_tasks(categories)
        bar = progress("eval") if progress else None
        erec = run_tasks(etasks, exp.ctx, checkpoint, client=client, on_done=bar, task_fn=task_fn)
        records.update(erec)
        held = [
            HeldOutRun(t.drive.drive_id, t.drive.weather, t.label, score_of(erec[t.key]), t.repeat)
            for t in etasks
        ]
        rows = [c.weather for c in categories]
        table = held_out_table(held, rows)
    result = FovOptResult(
        geometry=exp.geometry,
        grid=exp.grid,
        standard=exp.standard,
        standard_fov_vrf=exp.standard_fov_vrf,
        surfaces=tuple(surfaces),
        categories=categories,
        held_out=tuple(held),
        table=table,
        seed=exp.ctx.seed,
        camera=exp.ctx.camera,
    )
    return result, records


# --------------------------------------------------------------------------------------------
# The result file


RESULT_FORMAT = "lbl.fovopt"
RESULT_VERSION = 1
RESULT_SUFFIXES = (".json", ".parquet")


def _params(p: FovParams) -> dict[str, float]:
    return {"h_trap_m": p.h_trap_m, "w_m": p.w_m}


def _num(v: float) -> float | None:
    return None if not math.isfinite(float(v)) else round(float(v), 6)


def _surface_doc(s: DriveSurface, *, runs: bool) -> dict[str, Any]:
    b = s.best
    doc: dict[str, Any] = {
        "drive_id": s.drive_id,
        "weather": s.weather,
        "optimum": {"h_trap_m": _num(s.optimum[0]), "w_m": _num(s.optimum[1])},
        "best": {
            "grid_index": int(s.grid_index[b]),
            "h_trap_m": float(s.params[b, 0]),
            "w_m": float(s.params[b, 1]),
            "mu_m": _num(s.mu_m[b]),
            "sigma_m": _num(s.sigma_m[b]),
        },
        "runs": int(s.mu_m.size),
        "kept": int(s.kept.sum()),
        "failed": len(s.failures),
    }
    if runs:
        doc["points"] = [
            {
                "grid_index": int(s.grid_index[k]),
                "h_trap_m": float(s.params[k, 0]),
                "w_m": float(s.params[k, 1]),
                "mu_m": _num(s.mu_m[k]),
                "sigma_m": _num(s.sigma_m[k]),
                "n_outputs": int(s.n_outputs[k]),
                "kept": bool(s.kept[k]),
                "failure": s.failures.get(int(s.grid_index[k]), ""),
            }
            for k in range(s.mu_m.size)
        ]
    return doc


def result_document(
    result: FovOptResult,
    exp: Experiment,
    *,
    inputs: Mapping[str, Any],
    config_files: Mapping[str, str],
    runs: bool = True,
) -> dict[str, Any]:
    """The result as a JSON-ready document.

    Args:
        result: what :func:`run_experiment` returned.
        exp: the experiment.
        inputs: map and config provenance (paths, hashes).
        config_files: {weather: the vehicle config written for it}.
        runs: include every grid point of every drive (False: only the summaries).
    """
    g = result.geometry
    table = result.table
    doc: dict[str, Any] = {
        "format": RESULT_FORMAT,
        "version": RESULT_VERSION,
        "lbl_version": __version__,
        "created_utc": datetime.now(UTC).isoformat(timespec="seconds"),
        "seed": result.seed,
        "camera": result.camera,
        "grid": result.grid.spec(),
        "n_bins": exp.ctx.n_bins,
        "eval_seeds": exp.eval_seeds,
        "random_numbers": {
            "generator": "numpy SeedSequence(seed, spawn_key=(stage, drive index, stream index))",
            "grid": "common random numbers: every grid point of a drive uses stream "
            "(0, drive index, 0), so differences between grid points are the FOV's",
            "held_out": f"stream (1, drive index, k) for the {exp.eval_seeds} evaluation seed(s) "
            "k, shared by every FOV of the drive; a table cell is the mean over its drives of "
            "the mean μ over the seeds",
            "noise": "stream (2, drive index, 0) for drives noised by fov-opt",
        },
        "geometry": {
            "h_fix_m": g.h_fix_m,
            "near_width_m": 2.0 * g.near_half_width_m,
            "opening_slope": g.opening_slope,
        },
        "standard": {**_params(result.standard), "fov_vrf": result.standard_fov_vrf.tolist()},
        "inputs": {
            **inputs,
            "drives": [
                {
                    "index": d.index,
                    "path": d.path,
                    "drive_id": d.drive_id,
                    "weather": d.weather,
                    "fingerprint": d.fingerprint,
                    "role": "held_out" if d.index in exp.held_out else "train",
                    "noised": "by fov-opt" if d.noise is not None else "already",
                }
                for d in exp.drives
            ],
        },
        "drives": [_surface_doc(s, runs=runs) for s in result.surfaces],
        "categories": {
            c.weather: {
                **_params(c.params),
                "far_width_m": g.far_width(c.params),
                "fov_vrf": np.round(c.fov_vrf, 6).tolist(),
                "area_m2": polygon_signed_area(c.fov_vrf),
                "drives": list(c.drive_ids),
                "drive_optima": np.round(c.drive_optima, 6).tolist(),
                "config": config_files.get(c.weather, ""),
            }
            for c in result.categories
        },
        "held_out": [
            {
                "drive_id": r.drive_id,
                "weather": r.weather,
                "fov": r.fov,
                "repeat": r.repeat,
                "mu_m": _num(r.score.mu_m),
                "sigma_m": _num(r.score.sigma_m),
                "n_outputs": r.score.n_outputs,
                "failure": r.score.failure,
            }
            for r in result.held_out
        ],
        "table": None
        if table is None
        else {
            "rows": list(table.categories),
            "columns": list(table.fovs),
            "mean_m": [[_num(v) for v in row] for row in table.mean_m],
            "counts": table.counts.tolist(),
            "improvement_m": {c: _num(table.improvement(c)) for c in table.categories},
        },
    }
    return doc


def write_result(
    path: Path, doc: Mapping[str, Any], records: Mapping[str, Mapping[str, Any]]
) -> None:
    """Write the result atomically: ``.json`` the document; ``.parquet`` one row per run with
    the document (without the per-point lists) in the schema metadata under ``lbl.fovopt``.

    Raises:
        FormatError: another suffix, or the folder is not writable.
    """
    if path.suffix == ".json":
        with atomic_path(path) as tmp:
            tmp.write_text(json.dumps(doc, indent=1, sort_keys=True) + "\n", encoding="utf-8")
        return
    if path.suffix != ".parquet":
        raise FormatError(
            "the result must be a .json or .parquet file", where=str(path), hint="-o out/x.json"
        )
    import pyarrow as pa
    import pyarrow.parquet as pq

    kept = {
        (d["drive_id"], p["grid_index"]): p["kept"]
        for d in doc["drives"]
        for p in d.get("points", [])
    }
    rows = list(records.values())
    cols: dict[str, list[Any]] = {
        name: [r[name] for r in rows]
        for name in (
            "stage", "drive_id", "weather", "index", "label", "h_trap_m", "w_m",
            "mu_m", "sigma_m", "n_outputs", "failure", "seconds",
        )
    }  # fmt: skip
    cols["repeat"] = [int(r.get("repeat", 0)) for r in rows]  # absent in older checkpoints
    cols["kept"] = [
        kept.get((r["drive_id"], r["index"])) if r["stage"] == "grid" else None for r in rows
    ]
    summary = {k: v for k, v in doc.items() if k != "drives"}
    summary["drives"] = [{k: v for k, v in d.items() if k != "points"} for d in doc["drives"]]
    table = pa.table(cols).replace_schema_metadata(
        {RESULT_FORMAT: json.dumps(summary, sort_keys=True)}
    )
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp, compression="zstd")


class LazyClient:
    """A :func:`dask_client` started only when a task has to run (so that a run resumed with
    every task done starts no cluster). Use as a context manager."""

    def __init__(self, scheduler: str | None, workers: int | None, *, processes: bool = True):
        self.scheduler = scheduler
        self.workers = workers
        self.processes = processes
        self._stack = contextlib.ExitStack()
        self._client: Any | None = None

    def get(self) -> Any:
        """The client, started on the first call."""
        if self._client is None:
            cm = dask_client(self.scheduler, self.workers, processes=self.processes)
            self._client = self._stack.enter_context(cm)
        return self._client

    def __enter__(self) -> LazyClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self._stack.close()
        self._client = None
