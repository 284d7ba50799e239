"""``lbl noise``: replace a drive's GNSS and ego-motion by its noised reference (spec §12)."""

from __future__ import annotations

from pathlib import Path

import click
import numpy as np

from cli.common import SEED, FiniteRange, check_paths, echo


@click.command("noise")
@click.argument("drive", type=click.Path(exists=True, file_okay=False, path_type=Path))
@click.option(
    "-o",
    "--output",
    required=True,
    type=click.Path(path_type=Path),
    help="The noised NAME.drive folder to write.",
)
@click.option(
    "--sigma-long",
    type=FiniteRange(min=0),
    default=0.75,
    show_default=True,
    help="Longitudinal σ, metres.",
)
@click.option(
    "--sigma-lat",
    type=FiniteRange(min=0),
    default=0.75,
    show_default=True,
    help="Lateral σ, metres.",
)
@click.option(
    "--sigma-heading",
    type=FiniteRange(min=0),
    default=0.5,
    show_default=True,
    help="Heading σ, degrees.",
)
@click.option(
    "--interval",
    type=click.IntRange(min=1),
    default=2000,
    show_default=True,
    help="Reference samples between two draws of the absolute offsets (2000 = 10 s at 200 Hz).",
)
@click.option(
    "--gnss-rate",
    type=FiniteRange(min=0.1),
    default=10.0,
    show_default=True,
    help="Rate of the noised GNSS, Hz.",
)
@click.option("--seed", type=SEED, default=0, show_default=True, help="Seed of the noise.")
def noise(
    *,
    drive: Path,
    output: Path,
    sigma_long: float,
    sigma_lat: float,
    sigma_heading: float,
    interval: int,
    gnss_rate: float,
    seed: int,
) -> None:
    """Make a repeatable experiment drive from DRIVE's reference (spec §12, diss. App. D.6).

    The GNSS becomes the reference with piecewise-constant offsets (new longitudinal, lateral
    and heading offsets every --interval samples); the ego-motion becomes a jump-free signal
    that glides from one noised pose to the next (smoothstep). The reference and the detections
    stay as they are, so a localisation on the noised drive is scored against the truth.

    \b
    Example:
      lbl noise out/dry-1.drive -o out/dry-1-noised.drive --seed 3
    """
    from dataclasses import replace

    from formats.drive import read_drive, write_drive
    from lbl.noising import NoiseParams, noise_drive

    params = NoiseParams(sigma_long, sigma_lat, sigma_heading, interval)
    check_paths(inputs={"DRIVE": drive}, outputs={"-o": output}, folders=("-o",))
    src = read_drive(drive)
    noised = noise_drive(src, params, np.random.default_rng(seed), gnss_rate_hz=gnss_rate)
    extra = dict(noised.extra)
    extra["noise_seed"] = seed
    write_drive(replace(noised, extra=extra), output, sources=[drive])
    n_gnss, n_ego = len(noised.gnss), len(noised.egomotion)
    echo(f"noised drive: {output} ({n_gnss} GNSS fixes, {n_ego} ego-motion states, seed {seed})")
