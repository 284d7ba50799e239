"""The execution layer of ``lbl map DRIVE…`` and ``lbl update``: one TFM task per drive, a tree
of pairwise fusions, serially or on Dask (the cluster of ``lbl fov-opt``:
:func:`cli.fovopt_engine.dask_client`).

A drive task carries the drive's path, not its data: the worker reads the drive, maps it in the
fleet's ENU frame and writes the drive map to the run's folder of drive maps
(:mod:`formats.drivemaps`) before it returns it, so that a run that is interrupted — a killed
process, a lost worker — resumes from the drive maps already written. Nothing in a task draws a
random number and every fusion pairs the same two nodes whichever process runs it, so a serial
run, a run on any number of workers and a resumed run write the same map, to the bit.
"""

from __future__ import annotations

import functools
import hashlib
import json
import uuid
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from formats.drivemaps import drive_map_path, read_drive_map, write_drive_map
from formats.io import sha256_file
from lbl import __version__
from lbl.config import VehicleConfig
from lbl.fleet import DriveMap, FusedRows, Reduce, fuse_pair, fuse_trees
from lbl.frames import LocalFrame

__all__ = ["DriveTask", "FleetContext", "dask_reduce", "map_drive", "map_drives"]

#: Progress callback: (drives mapped, drives in all).
OnDone = Callable[[int, int], None]


@dataclass(frozen=True)
class DriveTask:
    """One drive to map.

    Attributes:
        index: its position among the inputs (0-based).
        path: the ``NAME.drive`` folder, as the workers can read it.
        key: the hash of everything its drive map depends on (:func:`task_key`).
        cache: the file its drive map is kept in (None: not kept).
    """

    index: int
    path: str
    key: str
    cache: str | None


@dataclass(frozen=True, eq=False)
class FleetContext:
    """What every drive task shares (sent to each worker once).

    Attributes:
        config: the vehicle config.
        motion: ``reference`` or ``gnss`` (:class:`lbl.mapping.MotionSource`).
        frame: the fleet's ENU frame.
    """

    config: VehicleConfig
    motion: str
    frame: LocalFrame


def task_key(drive: Path, ctx: FleetContext) -> str:
    """sha256 over the drive's manifest, the config, the motion, the frame and lbl's version."""
    parts = {
        "drive": sha256_file(drive / "manifest.json"),
        "config": ctx.config.sha256,
        "motion": ctx.motion,
        "frame": [ctx.frame.lon0_deg, ctx.frame.lat0_deg],
        "lbl": __version__,
    }
    return hashlib.sha256(json.dumps(parts, sort_keys=True).encode()).hexdigest()


def map_drive(
    task: DriveTask, ctx: FleetContext, progress: Callable[[float, float], None] | None = None
) -> DriveMap:
    """One drive mapped in the fleet's frame (and kept in its cache file); ``progress`` as
    :func:`lbl.mapping.build_map`'s."""
    from formats.drive import read_drive
    from lbl.mapping import MotionSource, build_map

    data = read_drive(Path(task.path))
    source = MotionSource(ctx.motion)
    result = build_map(data, ctx.config, source=source, frame=ctx.frame, progress=progress)
    out = DriveMap(data.drive_id, result.map, result.global_motion)
    if task.cache is not None:
        write_drive_map(Path(task.cache), out, task.key)
    return out


def map_drives(
    drives: Sequence[Path],
    ctx: FleetContext,
    *,
    cache_dir: Path | None,
    client: Any | None = None,
    on_done: OnDone | None = None,
    run_one: Callable[[DriveTask, FleetContext], DriveMap] = map_drive,
) -> list[DriveMap]:
    """Every drive's map, in input order: read from ``cache_dir`` where a drive map of the same
    inputs is kept, else made — in this process (``client`` None) or on Dask.

    Args:
        drives: the ``NAME.drive`` folders.
        ctx: config, motion, frame.
        cache_dir: where the drive maps are kept (None: nowhere; nothing resumes).
        client: a ``dask.distributed.Client`` or a :class:`cli.fovopt_engine.LazyClient`.
        on_done: progress callback.
        run_one: the task function (tests count the drives actually mapped with it).
    """
    tasks = []
    for i, d in enumerate(drives):
        cache = None if cache_dir is None else str(drive_map_path(cache_dir, i, d.stem))
        tasks.append(DriveTask(i, str(d), task_key(d, ctx), cache))
    out: dict[int, DriveMap] = {}
    for t in tasks:
        kept = None if t.cache is None else read_drive_map(Path(t.cache), t.key)
        if kept is not None:
            out[t.index] = kept
    todo = [t for t in tasks if t.index not in out]
    if on_done is not None:
        on_done(len(out), len(tasks))
    if todo and client is not None:
        from cli.fovopt_engine import LazyClient

        client = client.get() if isinstance(client, LazyClient) else client
        for index, dm in _on_dask(todo, ctx, client, run_one):
            out[index] = dm
            if on_done is not None:
                on_done(len(out), len(tasks))
    else:
        for t in todo:
            out[t.index] = run_one(t, ctx)
            if on_done is not None:
                on_done(len(out), len(tasks))
    return [out[i] for i in range(len(tasks))]


def _indexed(task: DriveTask, ctx: FleetContext, *, run_one: Callable[..., DriveMap]) -> Any:
    return task.index, run_one(task, ctx)


def _on_dask(
    tasks: Sequence[DriveTask],
    ctx: FleetContext,
    client: Any,
    run_one: Callable[[DriveTask, FleetContext], DriveMap],
) -> Iterator[tuple[int, DriveMap]]:
    """Submit every drive task; yield (index, drive map) in completion order."""
    from cli.fovopt_engine import submit_all

    fn = functools.partial(_indexed, run_one=run_one)
    yield from submit_all(client, fn, tasks, ctx, key=lambda t: f"fleet-drive-{t.index}")


def dask_reduce(client: Any) -> Reduce:
    """A :data:`lbl.fleet.Reduce` that runs the pairwise fusions of every kind's tree as Dask
    tasks: a fusion waits for its two children only, so the trees of all kinds run side by side
    and a level starts as soon as its inputs are there. The tree pairs the nodes as
    :func:`lbl.fleet.fuse_tree` does, so the roots are the same to the bit."""
    from cli.fovopt_engine import LazyClient

    def reduce(leaves: list[list[FusedRows]], vehicle: VehicleConfig) -> list[FusedRows]:
        if sum(len(nodes) for nodes in leaves) <= len(leaves):  # one drive: nothing to fuse
            return fuse_trees(leaves, vehicle)
        c = client.get() if isinstance(client, LazyClient) else client
        shared = c.scatter(vehicle, broadcast=True, hash=False)
        token = uuid.uuid4().hex[:8]
        roots = []
        for k, nodes in enumerate(leaves):
            level: list[Any] = c.scatter(list(nodes), hash=False)
            depth = 0
            while len(level) > 1:
                level = [
                    c.submit(fuse_pair, level[i], level[i + 1], shared, pure=False,
                             key=f"fleet-{token}-fuse-{k}-{depth}-{i}")
                    if i + 1 < len(level) else level[i]
                    for i in range(0, len(level), 2)
                ]  # fmt: skip
                depth += 1
            roots.append(level[0])
        return list(c.gather(roots))

    return reduce
