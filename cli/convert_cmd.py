"""``lbl convert``: convert a landmark map between formats."""

from __future__ import annotations

from pathlib import Path

import click

from cli.common import check_paths, is_quiet
from formats.maps import READ_FORMATS, STDOUT, WRITE_FORMATS
from lbl.errors import LblError, UsageError


@click.command("convert")
@click.argument("src", metavar="IN", type=click.Path(dir_okay=False, allow_dash=False))
@click.argument("dst", metavar="OUT", type=click.Path(dir_okay=False, allow_dash=True))
@click.option(
    "--to",
    "to_fmt",
    type=click.Choice(WRITE_FORMATS, case_sensitive=False),
    help="Output format (default: from OUT's extension; required when OUT is '-').",
)
@click.option(
    "--from",
    "from_fmt",
    type=click.Choice(READ_FORMATS, case_sensitive=False),
    help="Input format (default: from IN's extension).",
)
def convert(*, src: str, dst: str, to_fmt: str | None, from_fmt: str | None) -> None:
    """Convert the landmark map IN into OUT.

    Formats follow the extensions: .gml (GML 2.0), .nds (NDS-like SQLite), .csv (WKT, with a
    NAME.csv.meta.json metadata sidecar), .geojson, .gpkg; .osm (Lanelet2) can be read only.
    OUT '-' writes to standard output (give --to gml, geojson or csv), so the command
    composes with other tools; the summary then goes to standard error.

    \b
    Examples:
      lbl convert out/map.gml out/map.nds
      lbl convert out/map.gml - --to geojson | jq '.features | length'
    """
    from formats.maps import map_format, read_map, write_map

    if dst == STDOUT and to_fmt is None:
        raise UsageError(
            "OUT '-' is standard output and needs a format", hint="give --to gml, geojson or csv"
        )
    out_fmt = map_format(dst, to_fmt, writing=True)  # fail before reading a large input
    if to_fmt is not None and dst != STDOUT:
        try:
            named = map_format(dst)
        except LblError:
            named = None  # no map extension: --to alone says what it is
        if named is not None and named != out_fmt:
            raise UsageError(
                f"OUT {dst} is named .{named} but --to {out_fmt} would write {out_fmt} into it",
                hint=f"name it …{Path(dst).stem}.{out_fmt} or drop --to",
            )
    check_paths(inputs={"IN": src}, outputs={"OUT": None if dst == STDOUT else dst})
    lmap = read_map(src, fmt=from_fmt)
    write_map(lmap, dst, fmt=out_fmt)
    if not is_quiet():
        counts = ", ".join(f"{k} {n}" for k, n in lmap.counts().items())
        target = "standard output" if dst == STDOUT else dst
        click.echo(
            f"converted {len(lmap)} landmarks ({counts}) from {src} to {target} ({out_fmt})",
            err=dst == STDOUT,
        )
