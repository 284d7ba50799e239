"""``lbl warm-up``: compile the numba kernels into their on-disk cache ahead of the first use."""

from __future__ import annotations

import multiprocessing
import tempfile
import time
from pathlib import Path

import click

from cli.common import echo

#: The pipeline run on a short procedural drive, as ``lbl`` arguments; ``{d}`` is a scratch
#: folder. It reads every intermediate file back from disk, as a user's pipeline does, so the
#: kernels are compiled for the array types (read-only, layout) of real runs.
STEPS = (
    ("simulate", "world", "-o", "{d}/world.gpkg", "--length-km", "0.4", "--seed", "0"),
    ("simulate", "--map", "{d}/world.gpkg", "--seed", "1", "-o", "{d}/sim"),
    ("ingest", "{d}/sim", "-o", "{d}/warm.drive"),
    ("map", "{d}/warm.drive", "-o", "{d}/map.gpkg"),
    ("compare", "{d}/world.gpkg", "{d}/map.gpkg", "--drive", "{d}/warm.drive",
     "-o", "{d}/windows.csv"),
    ("localise", "{d}/warm.drive", "--map", "{d}/map.gpkg", "-o", "{d}/poses.csv"),
)  # fmt: skip


@click.command("warm-up")
def warm_up() -> None:
    """Compile the tracker's and the particle filter's kernels now.

    The inner loops of `lbl map`, `lbl localise`, `lbl compare` and `lbl sprt-fit` are compiled
    with numba on their first use after an installation (about three minutes on a 2-core
    machine) and cached beside the installed package, or in NUMBA_CACHE_DIR. This command pays
    that once, ahead of time — in a container build, or in the background while a first
    simulation or ingest runs — by mapping and localising a short simulated drive in a scratch
    folder that is removed afterwards, with the particle filter's kernels compiled on a second
    core beside the tracker's. With the cache warm it takes a few seconds.

    \b
    Example:
      lbl warm-up && lbl map drive.drive -o map.gpkg
    """
    from cli.main import lbl  # the group this command belongs to (imported late: it imports us)
    from lbl.errors import InputError

    start = time.perf_counter()
    try:
        scratch = tempfile.TemporaryDirectory(prefix="lbl-warm-up-")
    except OSError as exc:
        raise InputError(
            f"cannot create a scratch folder: {exc.strerror or exc}",
            where=tempfile.gettempdir(),
            hint="set TMPDIR to a writable folder",
        ) from exc
    with scratch as tmp:
        d, child = Path(tmp).as_posix(), None
        for step in STEPS:
            args = ["-q", *(a.format(d=d) for a in step)]
            status = lbl.main(args=args, prog_name="lbl", standalone_mode=False)
            if status:  # the step printed its one-line error
                raise click.exceptions.Exit(status)
            if step[0] == "ingest" and child is None:
                child = multiprocessing.get_context("spawn").Process(
                    target=_warm_particle_filter,
                    args=(f"{d}/world.gpkg", f"{d}/warm.drive"),
                    daemon=True,
                )
                child.start()
        if child is not None:
            child.join()
            if child.exitcode:  # only time is lost: `localise` compiled what it needed
                echo(f"warning: the particle filter's warm-up failed (exit {child.exitcode})")
    echo(f"kernels compiled and cached ({time.perf_counter() - start:.0f} s)")


def _warm_particle_filter(world: str, drive: str) -> None:
    """The particle filter's kernels, compiled in a child process beside the tracker's
    (:func:`lbl.localisation.warm_particle_filter` on the warm-up's world and drive)."""
    from cli.common import load_config
    from cli.localise_cmd import load_map, read_any_drive
    from lbl.localisation import warm_particle_filter

    cfg = load_config(None, seed=0, sensors=None)
    data = read_any_drive(Path(drive), cfg)
    warm_particle_filter(data, load_map(Path(world), data), cfg)
