"""The ``lbl`` click group with its central error handler.

An :class:`~lbl.errors.LblError` is printed as one line on stderr and exits with status 1
(:class:`~lbl.errors.UsageError` and click's usage errors with 2). Anything else escaping is a
bug and shows its traceback.
"""

from __future__ import annotations

import logging
import os
import signal
import sys
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import click

from lbl import __version__
from lbl.errors import LblError

log = logging.getLogger("lbl")


def _printable(text: str) -> str:
    """One line, whatever a file name or a parser's message holds (newlines, control
    characters shown escaped)."""
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


def usage_line(exc: click.UsageError) -> str:
    """Click's usage error as one line: the command, click's message, where help is."""
    path = exc.ctx.command_path if exc.ctx is not None else "lbl"
    return _printable(f"{path}: {exc.format_message()} (see {path} --help)")


class LblGroup(click.Group):
    """A click group that turns :class:`LblError` into one line and exit status 1."""

    def invoke(self, ctx: click.Context) -> Any:
        try:
            return super().invoke(ctx)
        except click.UsageError as exc:  # a bad option value, a missing argument: one line too
            click.echo(f"lbl: error: {usage_line(exc)}", err=True)
            ctx.exit(exc.exit_code)
        except LblError as exc:
            click.echo(f"lbl: error: {_printable(exc.one_line())}", err=True)
            ctx.exit(exc.exit_code)
        except KeyboardInterrupt:
            click.echo("lbl: interrupted", err=True)
            ctx.exit(130)


@click.group(cls=LblGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, "--version", prog_name="lbl")
@click.option("-v", "--verbose", count=True, help="More log output (-vv for debug).")
@click.option("-q", "--quiet", is_flag=True, help="Only errors; no progress bars or summaries.")
@click.pass_context
def lbl(ctx: click.Context, verbose: int, quiet: bool) -> None:
    """lbl — landmark-based mapping and localisation from series sensors.

    Turns drive logs (ROS bags or CSV/Parquet folders) into a sparse WGS84 landmark map and
    localises later drives in it from GNSS and odometry. Every command writes files the next one
    reads; most can also write a PDF report.
    """
    level = (
        logging.ERROR if quiet else (logging.WARNING, logging.INFO, logging.DEBUG)[min(verbose, 2)]
    )
    logging.basicConfig(level=level, format="lbl: %(levelname)s: %(message)s", stream=sys.stderr)
    for notice in _NOTICES:
        log.info("%s", notice)
    ctx.ensure_object(dict)
    ctx.obj["quiet"] = quiet
    ctx.obj["verbose"] = verbose


#: One-line notices of the start-up, logged (at INFO) once logging is set up.
_NOTICES: list[str] = []


def numba_cache_dir(package: Path, env: Mapping[str, str]) -> Path | None:
    """Where the compiled kernels are cached when numba's own choice would fail, else None.

    numba caches next to the sources (``lbl/__pycache__``); a read-only install (a container
    image, a shared site-packages, a user other than the installer) cannot write there, and
    ``cache=True`` then stops every command with "cannot cache function …: no locator
    available". The cache then goes to ``$XDG_CACHE_HOME/lbl/numba`` (``~/.cache/lbl/numba``),
    or beside the temporary files if that cannot be made either. ``NUMBA_CACHE_DIR`` set by
    the user is kept.
    """
    if env.get("NUMBA_CACHE_DIR") or os.access(package, os.W_OK):
        return None
    base = Path(env.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    for candidate in (
        base / "lbl" / "numba",
        Path(tempfile.gettempdir()) / f"lbl-numba-{os.getuid()}",
    ):
        try:
            candidate.mkdir(parents=True, exist_ok=True)
        except OSError:
            continue
        if os.access(candidate, os.W_OK):
            return candidate
    return None


def _use_writable_numba_cache() -> None:
    import lbl as package

    where = numba_cache_dir(Path(package.__file__).parent, os.environ)
    if where is not None:
        os.environ["NUMBA_CACHE_DIR"] = str(where)
        _NOTICES.append(f"the package folder is read-only: compiled kernels are cached in {where}")


def _register() -> None:
    from cli import config_cmd

    lbl.add_command(config_cmd.config)
    from cli import ingest_cmd

    lbl.add_command(ingest_cmd.ingest)
    from cli import map_cmd

    lbl.add_command(map_cmd.map_)
    from cli import noise_cmd

    lbl.add_command(noise_cmd.noise)
    from cli import convert_cmd, info_cmd

    lbl.add_command(convert_cmd.convert)
    lbl.add_command(info_cmd.info)
    from cli import compare_cmd

    lbl.add_command(compare_cmd.compare)
    from cli import fovopt_cmd

    lbl.add_command(fovopt_cmd.fov_opt)
    from cli import simulate_cmd

    lbl.add_command(simulate_cmd.simulate)
    from cli import evaluate_cmd, localise_cmd

    lbl.add_command(localise_cmd.localise)
    lbl.add_command(evaluate_cmd.evaluate)
    from cli import sprtfit_cmd

    lbl.add_command(sprtfit_cmd.sprt_fit)
    from cli import update_cmd

    lbl.add_command(update_cmd.update)
    from cli import warmup_cmd

    lbl.add_command(warmup_cmd.warm_up)


_use_writable_numba_cache()
_register()


def _terminated(signum: int, _frame: object) -> None:
    """SIGTERM ends the command as an exception would: the writers' ``finally`` blocks remove
    their temporaries, no half-written output stays (exit status 128 + 15)."""
    raise SystemExit(128 + signum)


def main() -> None:
    """Console-script entry point."""
    signal.signal(signal.SIGTERM, _terminated)
    try:
        rc = lbl.main(prog_name="lbl", standalone_mode=False)  # an exit code from ctx.exit
    except click.UsageError as exc:  # before any command: an unknown command, a bad -v
        click.echo(f"lbl: error: {usage_line(exc)}", err=True)
        sys.exit(exc.exit_code)
    except click.ClickException as exc:
        click.echo(f"lbl: error: {_printable(exc.format_message())}", err=True)
        sys.exit(exc.exit_code)
    except click.Abort:
        click.echo("lbl: interrupted", err=True)
        sys.exit(130)
    sys.exit(rc if isinstance(rc, int) else 0)


if __name__ == "__main__":  # python -m cli.main, where no console script is installed
    main()
