"""``lbl ingest``: a drive log (ROS bag or plain files) → the canonical ``NAME.drive`` dataset."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import click

from cli.common import ProgressBar, check_paths, echo, echo_json, load_config
from lbl.drive import WEATHER
from lbl.errors import UsageError


def _topics(items: tuple[str, ...]) -> dict[str, str]:
    from formats.rosbag import STREAMS

    out: dict[str, str] = {}
    for item in items:
        stream, sep, topic = item.partition("=")
        if not sep or not stream.strip() or not topic.strip():
            raise UsageError(f"--topic {item!r} is not STREAM=TOPIC", hint="e.g. gnss=/ublox/fix")
        key = stream.strip()
        if key not in STREAMS:
            raise UsageError(
                f"--topic {item!r}: unknown stream {key!r}", hint=f"streams: {', '.join(STREAMS)}"
            )
        # several --topic landmarks=… add patterns; other streams take the last one
        value = topic.strip()
        out[key] = f"{out[key]},{value}" if key == "landmarks" and key in out else value
    return out


def _origin(text: str | None) -> tuple[float, float] | None:
    if text is None:
        return None
    try:
        lon, lat = (float(v) for v in text.split(","))
    except ValueError:
        raise UsageError(f"--reference-origin {text!r} is not LON,LAT in degrees") from None
    return lon, lat


@click.command("ingest")
@click.argument("source", type=click.Path(path_type=Path))
@click.option(
    "-o",
    "--output",
    required=True,
    type=click.Path(path_type=Path),
    help="The NAME.drive dataset to write (replaced atomically if it exists).",
)
@click.option(
    "--config",
    "config_path",
    type=click.Path(exists=True, dir_okay=False),
    help="Vehicle config XML that names the sensors (default: the bundled test vehicle).",
)
@click.option(
    "--topic",
    "topics",
    multiple=True,
    metavar="STREAM=TOPIC",
    help="Map a bag topic to a stream (gnss, gnss_heading, egomotion, reference, "
    "reference_heading, landmarks, metadata); landmarks takes glob patterns. Repeatable.",
)
@click.option(
    "--reference-origin",
    metavar="LON,LAT",
    help="ENU origin, degrees, of a reference logged as nav_msgs/Odometry.",
)
@click.option("--drive-id", help="Drive id (default: from the log's metadata, else its name).")
@click.option("--weather", type=click.Choice(WEATHER), help="Weather tag (default: the log's).")
@click.option(
    "--strict",
    is_flag=True,
    help="Refuse what is otherwise a warning: detections beyond 1 km of their sensor or more "
    "than 5 m outside every field of view of the vehicle config (a wrong config or frame?).",
)
@click.option("--json", "as_json", is_flag=True, help="Print the ingest report as JSON.")
def ingest(
    *,
    source: Path,
    output: Path,
    config_path: str | None,
    topics: tuple[str, ...],
    reference_origin: str | None,
    drive_id: str | None,
    weather: str | None,
    strict: bool,
    as_json: bool,
) -> None:
    """Read the drive log SOURCE, check it, and write the canonical NAME.drive dataset.

    SOURCE is a ROS 1 .bag, a ROS 2 bag (its folder, or its .db3 / .mcap file), a folder of
    plain tables (gnss, egomotion, [reference], [detections] as .csv or .parquet, plus
    drive.json) or an existing NAME.drive. Every message is checked: stamps must not go back,
    values must be finite, coordinates in range, detection frames must be sensors of the
    vehicle config and their kinds observable by them. Exact duplicate stamps are dropped and
    counted. The summary gives counts, rates, duration, distance and gaps.

    \b
    Examples:
      lbl ingest fixtures/comma2k19-example-1 -o out/comma.drive
      lbl ingest run42.mcap -o out/run42.drive --config car.xml --topic gnss=/ublox/fix
    """
    from formats.drive import SUFFIX, write_drive
    from formats.ingest import ingest as run_ingest

    if output.suffix != SUFFIX:
        raise UsageError("the output must be a NAME.drive folder", where=str(output))
    check_paths(
        inputs={"SOURCE": source, "--config": config_path},
        outputs={"-o": output},
        folders=("-o",),
    )
    config = load_config(config_path)
    bar = ProgressBar("ingest", "messages")
    try:
        drive, report = run_ingest(
            source,
            config=config,
            topics=_topics(topics) or None,
            reference_origin=_origin(reference_origin),
            progress=bar,
            strict=strict,
        )
    finally:
        bar.close()
    changes = {k: v for k, v in (("drive_id", drive_id), ("weather", weather)) if v}
    if changes:
        drive = drive.with_(**changes)
        report = dataclasses.replace(report, drive_id=drive.drive_id, weather=drive.weather)
    write_drive(drive, output, sources=report.sources, config=config)
    if as_json:
        echo_json({"output": str(output), **report.as_dict()})
        return
    for line in report.summary_lines():
        echo(line)
    echo(f"wrote {output}")
