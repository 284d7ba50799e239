"""``lbl config``: check and show vehicle configurations (spec §4.3)."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from pathlib import Path

import click

from cli.common import echo
from formats.vehicle_config import (
    default_vehicle_config,
    load_vehicle_config,
    schema_path,
    vehicle_config_to_xml,
    write_vehicle_config,
)
from lbl.config import SensorConfig, StaticLimits, VehicleConfig
from lbl.landmarks import Kind

_FILE = click.Path(path_type=Path)


@click.group()
def config() -> None:
    """Validate vehicle configurations and show the effective defaults.

    A vehicle configuration is one XML file (spec §4.3) describing the landmark sensors — mounting,
    field of view, error model, SPRT rates and static limits per landmark kind — and the settings
    of tracking and fusion, association, SPRT and the particle filter. Anything left out takes the
    default of spec §15. The schema ships with lbl (formats/schemas/vehicle.xsd).

    \b
    Start from the bundled test vehicle:
      lbl config show -o my-car.xml
      lbl config check my-car.xml
    """


@config.command("check")
@click.argument("file", type=_FILE)
def check(file: Path) -> None:
    """Validate FILE and print its sensors, landmark kinds and SPRT values.

    FILE is checked against the schema and for consistency (counter-clockwise convex fields of
    view, limits that fit their kind, minimum ≤ maximum, bin counts). A valid file prints one
    table of sensors (rate, latency, mounting, FOV area, error model) and one of landmark kinds
    with P_D, P_G, beta_NT, beta_FA and what follows from them: the initial likelihood ratio L0,
    the initial belief ln L0 and the belief change of a miss, ln(1 − P_D·P_G); then the global
    SPRT thresholds. An invalid file prints one line naming the file, line and element, and the
    command exits with status 1.
    """
    cfg = load_vehicle_config(file)
    for line in describe(cfg):
        echo(line)


@config.command("show")
@click.argument("file", type=_FILE, required=False)
@click.option(
    "-o",
    "--output",
    type=_FILE,
    help="Write the XML to this file (atomically) instead of printing it.",
)
def show(file: Path | None, output: Path | None) -> None:
    """Print the effective configuration of FILE with every default filled in.

    Without FILE, the bundled test vehicle of the dissertation (spec §4.1) is shown. The output
    is a complete vehicle configuration that `lbl config check` accepts, so it is a good place
    to start a configuration of your own. Cameras whose height follows their mounting get the
    height written out; static limits without a maximum stay open.
    """
    from cli.common import check_paths

    check_paths(inputs={"FILE": file}, outputs={"-o": output}, suffixes={"-o": (".xml",)})
    cfg = load_vehicle_config(file) if file is not None else default_vehicle_config()
    cfg = _explicit(cfg)
    if output is None:
        click.echo(vehicle_config_to_xml(cfg).decode("utf-8"), nl=False)
        return
    write_vehicle_config(cfg, output)
    echo(f"wrote {output}")


def _explicit(cfg: VehicleConfig) -> VehicleConfig:
    """The config with camera heights taken from the mountings written out."""
    sensors = tuple(
        dataclasses.replace(
            s, error_model=dataclasses.replace(s.error_model, height_m=s.camera_height_m)
        )
        if s.error_model.model == "camera"
        else s
        for s in cfg.sensors
    )
    return dataclasses.replace(cfg, sensors=sensors)


# --------------------------------------------------------------------------------------------
# The summary printed by `check`


def _table(headers: Sequence[str], rows: Sequence[Sequence[str]], right: set[int]) -> list[str]:
    """Align columns; the columns in ``right`` are right-aligned."""
    widths = [max(len(r[i]) for r in [headers, *rows]) for i in range(len(headers))]

    def line(cells: Sequence[str]) -> str:
        parts = [
            c.rjust(w) if i in right else c.ljust(w)
            for i, (c, w) in enumerate(zip(cells, widths, strict=True))
        ]
        return "  ".join(parts).rstrip()

    return [line(headers), *(line(r) for r in rows)]


def _g(v: float, digits: int = 3) -> str:
    return f"{v:.{digits}g}"


def _error_model_text(s: SensorConfig) -> str:
    em = s.error_model
    if em.model == "lidar":
        return f"lidar σ_d {_g(em.sigma_d_m)} m, σ_α {_g(em.sigma_alpha_deg)}°"
    own = "" if em.height_m is not None else " (mounting)"
    return (
        f"camera c {_g(em.focal_px, 5)} px, h {_g(s.camera_height_m)} m{own}, "
        f"σ {_g(em.sigma_px)} px"
    )


def _span(lo: float, hi: float) -> str:
    return f"≥ {_g(lo)}" if math.isinf(hi) else f"{_g(lo)}–{_g(hi)}"


def _limits_text(limits: StaticLimits, kind: Kind) -> str:
    if kind is Kind.PO:
        return f"diameter {_span(limits.po_min_diameter, limits.po_max_diameter)} m"
    if kind is Kind.DL:
        return (
            f"length {_span(limits.dl_min_length, limits.dl_max_length)} m, "
            f"width {_span(limits.dl_min_width, limits.dl_max_width)} m"
        )
    return (
        f"length ≥ {_g(limits.pl_min_length)} m, "
        f"width {_span(limits.pl_min_width, limits.pl_max_width)} m"
    )


def _sensor_rows(cfg: VehicleConfig) -> list[list[str]]:
    rows = []
    for s in cfg.sensors:
        m = s.mounting
        mounting = f"({_g(m.x)}, {_g(m.y)}, {_g(m.z)}) m, yaw {_g(m.yaw_deg)}°"
        if m.roll_deg or m.pitch_deg:
            mounting += f", roll {_g(m.roll_deg)}°, pitch {_g(m.pitch_deg)}°"
        rows.append(
            [
                s.name,
                str(s.id),
                "yes" if s.enabled else "no",
                _g(s.rate_hz),
                _g(s.latency_s * 1e3),
                mounting,
                f"{s.fov_area_m2:.1f}",
                " ".join(k.value for k in s.kinds),
                _error_model_text(s),
            ]
        )
    return rows


def _kind_rows(cfg: VehicleConfig) -> list[list[str]]:
    rows = []
    for s in cfg.sensors:
        for kind, kc in s.kinds.items():
            p = kc.sprt
            miss = 1.0 - p.p_d * p.p_g
            rows.append(
                [
                    s.name,
                    kind.value,
                    f"{p.p_d:.3f}",
                    f"{p.p_g:.3f}",
                    f"{p.beta_nt:.3f}",
                    f"{p.beta_fa:.3f}",
                    f"{cfg.sprt.l0(p):.3f}",
                    f"{cfg.sprt.initial_llr(p):+.3f}",
                    f"{math.log(miss):+.3f}" if miss > 0 else "-inf",
                    str(len(p.distance_bins_m) - 1) if p.distance_bins_m else "-",
                    _limits_text(s.limits, kind),
                ]
            )
    return rows


_SENSOR_HEADERS = (
    *("sensor", "id", "enabled", "rate Hz", "latency ms", "mounting (x, y, z)", "FOV m²"),
    *("kinds", "error model"),
)
_KIND_HEADERS = (
    *("sensor", "kind", "P_D", "P_G", "beta_NT", "beta_FA", "L0", "ln L0", "miss Δ"),
    *("bins", "static limits"),
)


def describe(cfg: VehicleConfig) -> list[str]:
    """The lines `lbl config check` prints for a configuration."""
    n_on = len(cfg.enabled_sensors)
    lines = [
        f"{cfg.source or 'built-in config'}: valid vehicle config {cfg.name!r} "
        f"({len(cfg.sensors)} sensors, {n_on} enabled; sha256 {cfg.sha256[:12] or '-'})",
        "",
    ]
    lines += _table(
        _SENSOR_HEADERS,
        _sensor_rows(cfg),
        right={1, 3, 4, 6},
    )
    lines.append("")
    lines += _table(
        _KIND_HEADERS,
        _kind_rows(cfg),
        right={2, 3, 4, 5, 6, 7, 8, 9},
    )
    sp, a = cfg.sprt, cfg.association
    l0 = "β_NT/β_FA" if sp.l0_from_rates else "1"
    lines += [
        "",
        f"SPRT: alpha {_g(sp.alpha)}, beta {_g(sp.beta)} → confirm at LLR ≥ A = "
        f"{sp.threshold_a:.3f}, delete at LLR ≤ B = {sp.threshold_b:.3f}, cap {sp.llr_max:.3f}; "
        f"L0 = {l0}" + ("; distance-dependent rates" if sp.distance_dependent else ""),
        f"association: {a.gate.value} gate, P_G {_g(a.p_g)} (γ = {a.gamma:.3f}), "
        f"{a.covariance.value} covariance, {'optimal' if a.optimal else 'greedy'} assignment, "
        f"PL gate {_g(a.pl_gate_m)} m, PL width gate "
        + (f"{_g(a.pl_width_gate_m)} m" if a.pl_width_gate_m > 0 else "off"),
        f"seed {cfg.seed}; schema {schema_path()}",
    ]
    return lines
