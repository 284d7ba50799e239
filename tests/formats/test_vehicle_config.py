"""The vehicle configuration file: bundled test vehicle, round trips, broken files (spec §4.3)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from lxml import etree

from formats.io import sha256_file
from formats.vehicle_config import (
    default_vehicle_config,
    load_vehicle_config,
    schema_path,
    vehicle_config_to_xml,
    write_vehicle_config,
)
from lbl.config import (
    AssociationConfig,
    CovarianceMode,
    ErrorModel,
    GateType,
    KindConfig,
    PassCheckConfig,
    PlmConfig,
    PlMergeConfig,
    PositionUpdate,
    SensorConfig,
    SprtConfig,
    SprtParams,
    StaticLimits,
    TfmConfig,
    VehicleConfig,
)
from lbl.errors import ConfigError, FormatError, LblError
from lbl.frames import Mounting
from lbl.landmarks import Kind

ROOT = Path(__file__).resolve().parents[2]
FIXTURE = ROOT / "fixtures" / "vehicle" / "test-vehicle.xml"
PACKAGED = ROOT / "formats" / "schemas" / "test-vehicle.xml"

# Spec §4.1 / §4.3 (Table 5.1): name → (id, enabled, rate, latency, (x, y, z, yaw), FOV, model,
# focal or None, {kind: (P_D, β_NT, β_FA)})
SPEC = {
    "lidar": (
        1, True, 25.0, 0.045, (3.9, 0.0, 0.30, 0.0),
        [(3.9, -5), (28.9, -5), (28.9, 5), (3.9, 5)], "lidar", None,
        {Kind.DL: (0.73, 0.698, 0.254), Kind.PO: (0.696, 0.459, 0.26)},
    ),
    "front_camera": (
        2, False, 36.0, 0.085, (1.9, 0.0, 1.30, 0.0),
        [(5, -5), (30, -12.5), (30, 12.5), (5, 5)], "camera", 1484.0,
        {Kind.DL: (0.569, 0.46, 0.381), Kind.PL: (0.548, 0.566, 0.313)},
    ),
    "fisheye_front": (
        3, True, 30.0, 0.050, (3.9, 0.0, 0.525, 0.0),
        [(3.9, -2.5), (9.9, -2.5), (9.9, 2.5), (3.9, 2.5)], "camera", 370.0,
        {Kind.DL: (0.81, 0.767, 0.16), Kind.PL: (0.75, 0.584, 0.325)},
    ),
    "fisheye_rear": (
        4, True, 30.0, 0.050, (-1.1, 0.0, 0.785, 180.0),
        [(-7.1, -3), (-1.1, -3), (-1.1, 3), (-7.1, 3)], "camera", 370.0,
        {Kind.DL: (0.837, 0.77, 0.244), Kind.PL: (0.767, 0.601, 0.343)},
    ),
    "fisheye_left": (
        5, True, 30.0, 0.050, (2.0, 1.0, 0.97, 90.0),
        [(-5, 1), (9, 1), (9, 4), (-5, 4)], "camera", 370.0,
        {Kind.DL: (0.846, 0.784, 0.224), Kind.PL: (0.735, 0.704, 0.334)},
    ),
    "fisheye_right": (
        6, True, 30.0, 0.050, (2.0, -1.0, 0.97, -90.0),
        [(-5, -4), (9, -4), (9, -1), (-5, -1)], "camera", 370.0,
        {Kind.DL: (0.812, 0.752, 0.19), Kind.PL: (0.736, 0.624, 0.321)},
    ),
}  # fmt: skip


# --------------------------------------------------------------------------------------------
# The bundled file


def test_packaged_copy_is_byte_identical_to_the_fixture() -> None:
    assert PACKAGED.read_bytes() == FIXTURE.read_bytes()


def test_every_bundled_vehicle_is_its_fixture_and_loads() -> None:
    from formats.vehicle_config import (
        BUNDLED_VEHICLES,
        bundled_vehicle_config,
        bundled_vehicle_text,
    )

    assert "poles-lidar360" in BUNDLED_VEHICLES and "test-vehicle" in BUNDLED_VEHICLES
    for name in BUNDLED_VEHICLES:
        fixture = ROOT / "fixtures" / "vehicle" / f"{name}.xml"
        assert bundled_vehicle_text(name) == fixture.read_bytes(), name
        assert bundled_vehicle_config(name).name == name
    poles = bundled_vehicle_config("poles-lidar360")
    (lidar,) = poles.enabled_sensors
    assert set(lidar.kinds) == {Kind.PO}


def test_bundled_vehicle_has_the_spec_values() -> None:
    cfg = load_vehicle_config(FIXTURE)
    assert cfg.name == "test-vehicle"
    assert cfg.source == str(FIXTURE)
    assert cfg.sha256 == sha256_file(FIXTURE)
    assert cfg.sensor_names == tuple(SPEC)
    assert [s.name for s in cfg.enabled_sensors] == [n for n in SPEC if n != "front_camera"]
    for name, (sid, enabled, rate, latency, pose, fov, model, focal, kinds) in SPEC.items():
        s = cfg.sensor(name)
        assert (s.id, s.enabled, s.rate_hz, s.latency_s) == (sid, enabled, rate, latency)
        assert s.mounting == Mounting(pose[0], pose[1], pose[2], 0.0, 0.0, pose[3])
        np.testing.assert_array_equal(s.fov_vrf, np.array(fov, dtype=float))
        assert s.error_model.model == model
        if model == "lidar":
            assert (s.error_model.sigma_d_m, s.error_model.sigma_alpha_deg) == (0.10, 3.0)
        else:
            assert s.error_model.focal_px == focal
            assert s.error_model.sigma_px == 1.0
            assert s.error_model.height_m is None
            assert s.camera_height_m == pose[2]
        assert list(s.kinds) == list(kinds)
        for kind, (p_d, beta_nt, beta_fa) in kinds.items():
            assert s.kinds[kind].sprt == SprtParams(p_d, beta_nt, beta_fa, p_g=0.99)
        lim = s.limits
        if Kind.PO in kinds:
            assert (lim.po_min_diameter, lim.po_max_diameter) == (0.05, 1.0)
        if Kind.DL in kinds:
            assert (lim.dl_min_length, lim.dl_max_length) == (0.3, 8.0)
            assert (lim.dl_min_width, lim.dl_max_width) == (0.05, 0.8)
        if Kind.PL in kinds:
            assert (lim.pl_min_length, lim.pl_min_width, lim.pl_max_width) == (1.0, 0.05, 0.8)
    # the global sections spell out the spec §15 defaults, but for the PO/DL position update
    # (covariance-weighted for this lidar + fisheye car; see the comment in the file)
    assert cfg.sprt == SprtConfig()
    assert cfg.association == AssociationConfig()
    assert cfg.tfm == dataclasses.replace(
        TfmConfig(),
        update_po=PositionUpdate.COVARIANCE_WEIGHTED,
        update_dl=PositionUpdate.COVARIANCE_WEIGHTED,
    )
    assert cfg.plm == PlmConfig()
    assert cfg.seed == 0
    assert cfg.sprt.threshold_a == pytest.approx(4.595, abs=1e-3)
    assert cfg.association.gamma == pytest.approx(9.21, abs=1e-2)


def test_default_vehicle_config_is_the_bundled_file() -> None:
    cfg = default_vehicle_config()
    assert cfg.equivalent(load_vehicle_config(FIXTURE))
    assert cfg.sha256 == sha256_file(FIXTURE)
    assert default_vehicle_config() is cfg  # cached


def test_schema_is_packaged_next_to_the_module() -> None:
    assert schema_path().is_file()
    assert schema_path().parent == PACKAGED.parent


# --------------------------------------------------------------------------------------------
# Round trips


def _rich_config() -> VehicleConfig:
    """A config that uses every feature: bins, tilted mounting, explicit height, non-defaults."""
    base = load_vehicle_config(FIXTURE)
    tilted = dataclasses.replace(
        base.sensors[1],
        mounting=Mounting(1.9, 0.05, 1.31, 0.5, -1.25, 0.3),
        error_model=ErrorModel("camera", focal_px=1490.5, height_m=1.2875, sigma_px=0.7),
        kinds={
            Kind.PL: KindConfig(
                Kind.PL,
                SprtParams(
                    0.5,
                    0.6,
                    0.3,
                    p_g=0.95,
                    distance_bins_m=(5.0, 10.0, 17.5, 30.0),
                    p_d_bins=(0.7, 0.55, 0.31),
                    beta_fa_bins=(0.2, 0.3, 0.4),
                ),
            )
        },
        limits=StaticLimits(pl_min_length=2.0, pl_min_width=0.1),
        enabled=True,
    )
    return dataclasses.replace(
        base,
        name="rich car",
        sensors=(base.sensors[0], tilted, *base.sensors[2:]),
        sprt=SprtConfig(0.02, 0.005, False, 1.5, True),
        association=AssociationConfig(
            GateType.RECTANGULAR, 0.95, 1.5, 0.75, CovarianceMode.TRACK, True, 0.5
        ),
        tfm=TfmConfig(
            -12.5,
            0.1,
            PositionUpdate.NEWEST,
            PositionUpdate.LENGTH_WEIGHTED,
            PositionUpdate.COVARIANCE_WEIGHTED,
            0.25,
            0.03,
            0.2,
        ),
        plm=PlmConfig(
            50,
            5000,
            0.1,
            3.0,
            0.0,
            1.0,
            1e-4,
            0.0,
            0.1,
            0.2,
            0.1,
            5.0,
            80.0,
            "gaussian",
            20.0,
            True,
        ),
        seed=2**40 + 7,
    )


@pytest.mark.parametrize("make", [lambda: load_vehicle_config(FIXTURE), _rich_config])
def test_write_read_round_trip_is_exact(make: object, tmp_path: Path) -> None:
    cfg = make()  # type: ignore[operator]
    out = tmp_path / "car.xml"
    write_vehicle_config(cfg, out)
    back = load_vehicle_config(out)
    assert back.equivalent(cfg)
    assert back.source == str(out) and back.sha256 == sha256_file(out)
    # writing what was read gives the same bytes
    assert vehicle_config_to_xml(back) == out.read_bytes()
    # no temporary file left behind
    assert sorted(p.name for p in tmp_path.iterdir()) == ["car.xml"]


def test_pl_merge_settings_round_trip(tmp_path: Path) -> None:
    base = default_vehicle_config()
    merge = PlMergeConfig(False, 2.5, 7.5, 0.08, 0.0625, 1.25, 7.5)
    cfg = dataclasses.replace(base, tfm=dataclasses.replace(base.tfm, pl_merge=merge))
    out = tmp_path / "merge.xml"
    write_vehicle_config(cfg, out)
    text = out.read_text()
    assert '<plMerge enabled="false" maxGap="2.5" maxAngleDeg="7.5"' in text
    assert 'minLength="7.5"' in text
    back = load_vehicle_config(out)
    assert back.tfm.pl_merge == merge
    assert back.equivalent(cfg)
    assert not back.equivalent(base)
    # a file without <plMerge> takes the defaults
    assert load_vehicle_config(FIXTURE).tfm.pl_merge == PlMergeConfig()


def test_pass_check_settings_round_trip(tmp_path: Path) -> None:
    base = default_vehicle_config()
    check = PassCheckConfig(False, 4, 3, 0.5, 12.5, 0.5, 20.0)
    cfg = dataclasses.replace(base, tfm=dataclasses.replace(base.tfm, pass_check=check))
    out = tmp_path / "check.xml"
    write_vehicle_config(cfg, out)
    assert (
        '<passCheck enabled="false" minVisits="4" minConfirmed="3" minShare="0.5" '
        'visitGap="12.5" minInFov="0.5" plMaxLength="20"/>' in out.read_text()
    )
    back = load_vehicle_config(out)
    assert back.tfm.pass_check == check and back.equivalent(cfg) and not back.equivalent(base)
    assert load_vehicle_config(FIXTURE).tfm.pass_check == PassCheckConfig()
    with pytest.raises(ConfigError, match="min_confirmed"):
        PassCheckConfig(min_visits=2, min_confirmed=3)


def test_equivalent_notices_a_change() -> None:
    cfg = _rich_config()
    other = dataclasses.replace(cfg, sensors=(cfg.sensors[0], *cfg.sensors[1:-1]))
    assert not cfg.equivalent(other)
    moved = dataclasses.replace(cfg.sensors[0], fov_vrf=cfg.sensors[0].fov_vrf + 0.5)
    assert not cfg.equivalent(dataclasses.replace(cfg, sensors=(moved, *cfg.sensors[1:])))


finite = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False)
prob = st.floats(1e-9, 1.0, allow_nan=False).filter(lambda v: v > 0)


@settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    x=finite, y=finite, z=st.floats(0.01, 10.0), yaw=st.floats(-360.0, 360.0),
    p_d=prob, beta_nt=prob, beta_fa=prob, rate=st.floats(1e-3, 1e4),
    latency=st.floats(0.0, 10.0), scale=st.floats(1e-3, 1e3),
)  # fmt: skip
def test_round_trip_keeps_every_float_exactly(
    tmp_path: Path,
    *,
    x: float,
    y: float,
    z: float,
    yaw: float,
    p_d: float,
    beta_nt: float,
    beta_fa: float,
    rate: float,
    latency: float,
    scale: float,
) -> None:
    base = default_vehicle_config()
    s = base.sensors[2]
    changed = dataclasses.replace(
        s,
        mounting=Mounting(x, y, z, 0.0, 0.0, yaw),
        fov_vrf=s.fov_vrf * scale,
        rate_hz=rate,
        latency_s=latency,
        kinds={
            Kind.DL: KindConfig(Kind.DL, SprtParams(p_d, beta_nt, beta_fa)),
            Kind.PL: KindConfig(Kind.PL, SprtParams(beta_fa, p_d, beta_nt, p_g=beta_nt)),
        },
    )
    cfg = dataclasses.replace(base, sensors=(changed,))
    out = tmp_path / "h.xml"
    write_vehicle_config(cfg, out)
    assert load_vehicle_config(out).equivalent(cfg)


MINIMAL = """<vehicle>
  <sensor id="0" name="cam" rate="10">
    <position x="1" y="0" z="1.5"/>
    <fov><point x="2" y="-1"/><point x="12" y="-4"/><point x="12" y="4"/><point x="2" y="1"/></fov>
    <errorModel type="camera"/>
    <landmarks><kind name="PL"><sprt P_D="0.8" beta_NT="0.6" beta_FA="0.3"/></kind></landmarks>
  </sensor>
</vehicle>
"""


def test_minimal_file_takes_the_defaults(tmp_path: Path) -> None:
    path = tmp_path / "mini-car.xml"
    path.write_text(MINIMAL)
    cfg = load_vehicle_config(path)
    assert cfg.name == "mini-car"  # the file's stem
    s = cfg.sensor("cam")
    assert (s.latency_s, s.enabled, s.limits) == (0.0, True, StaticLimits())
    assert s.mounting == Mounting(1.0, 0.0, 1.5)
    assert s.error_model == ErrorModel("camera")
    assert s.camera_height_m == 1.5
    assert s.kinds[Kind.PL].sprt == SprtParams(0.8, 0.6, 0.3)
    assert (cfg.sprt, cfg.association, cfg.tfm, cfg.plm, cfg.seed) == (
        SprtConfig(),
        AssociationConfig(),
        TfmConfig(),
        PlmConfig(),
        0,
    )


def test_xsd_defaults_agree_with_the_dataclass_defaults(tmp_path: Path) -> None:
    """Filling in the XSD's default="..." values must not change the loaded config."""
    xml = MINIMAL.replace(
        "</vehicle>",
        "<sprt/><association/><tfm><positionUpdate/><motionNoise/><plMerge/></tfm><plm/><seed/>"
        "</vehicle>",
    )
    bare = tmp_path / "bare.xml"
    bare.write_text(xml)
    parser = etree.XMLParser(
        schema=etree.XMLSchema(etree.parse(str(schema_path()))), attribute_defaults=True
    )
    filled = tmp_path / "filled.xml"
    filled.write_bytes(etree.tostring(etree.fromstring(xml.encode(), parser)))
    assert b'llrMaxFactor="2"' in filled.read_bytes()  # the defaults were applied
    a, b = load_vehicle_config(bare), load_vehicle_config(filled)
    assert dataclasses.replace(b, name=a.name).equivalent(a)


# --------------------------------------------------------------------------------------------
# Broken files: one line naming the file and the line


def _edit(old: str, new: str, count: int = 1) -> tuple[str, str]:
    text = FIXTURE.read_text()
    assert old in text, old
    return text.replace(old, new, count), new


_LIDAR_FOV = """      <point x="3.9" y="-5"/>
      <point x="28.9" y="-5"/>
      <point x="28.9" y="5"/>
      <point x="3.9" y="5"/>"""
_BOMB = """<?xml version="1.0"?>
<!DOCTYPE vehicle [
 <!ENTITY lol "lol">
 <!ENTITY lol2 "&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;">
 <!ENTITY lol3 "&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;">
 <!ENTITY lol4 "&lol3;&lol3;&lol3;&lol3;&lol3;&lol3;&lol3;&lol3;&lol3;&lol3;">
]>
<vehicle name="&lol4;"><sensor>&lol4;</sensor></vehicle>
"""
_XXE = """<?xml version="1.0"?>
<!DOCTYPE vehicle [
 <!ENTITY xxe SYSTEM "file:///etc/passwd">
]>
<vehicle name="x">&xxe;</vehicle>
"""

#: id → (file text, text whose first line is the expected error line, expected message part)
BROKEN: dict[str, tuple[str, str, str]] = {
    "clockwise-fov": (
        _edit(_LIDAR_FOV, "\n".join(reversed(_LIDAR_FOV.splitlines())))[0],
        '<fov type="polygon">',
        "FOV polygon is not counter-clockwise",
    ),
    "non-convex-fov": (
        _edit(_LIDAR_FOV, _LIDAR_FOV.replace('y="5"/>\n', 'y="5"/>\n<point x="9" y="0"/>\n', 1))[0],
        '<fov type="polygon">',
        "not convex",
    ),
    "duplicate-sensor-name": (
        _edit('name="front_camera"', 'name="lidar"')[0],
        '<sensor id="2"',
        "duplicate sensor name 'lidar'",
    ),
    "not-xml": ("this is not XML\n", "this is not XML", "not a well-formed vehicle config"),
    "truncated": (FIXTURE.read_text()[:2000], "", "not a well-formed vehicle config"),
    "wrong-root": (
        '<?xml version="1.0"?>\n<config name="x"/>\n',
        '<config name="x"/>',
        "root element is <config>, not <vehicle>",
    ),
    "unknown-sensor-attribute": (
        *_edit('name="lidar" latency', 'name="lidar" colour="red" latency'),
        "element sensor: unknown attribute colour",
    ),
    "p-d-out-of-range": (
        *_edit('<sprt P_D="0.73"', '<sprt P_D="1.7"'),
        "element sprt: attribute P_D 1.7 not in (0, 1]",
    ),
    "p-d-not-a-number": (
        *_edit('<sprt P_D="0.73"', '<sprt P_D="NaN"'),
        "element sprt: attribute P_D",
    ),
    "missing-rate": (
        *_edit('latency="0.045" rate="25"', 'latency="0.045"'),
        "element sensor: attribute rate is required but missing",
    ),
    "limit-of-another-kind": (
        *_edit('<limits minDiameter="0.05" maxDiameter="1.0"/>', '<limits minLength="0.05"/>'),
        "element limits: attribute minLength does not apply to kind PO",
    ),
    "limits-out-of-order": (
        *_edit('minDiameter="0.05" maxDiameter="1.0"', 'minDiameter="2" maxDiameter="1.0"'),
        "attribute minDiameter 2 exceeds maxDiameter 1",
    ),
    "camera-attribute-on-lidar": (
        *_edit('<errorModel type="lidar"', '<errorModel type="lidar" focal_px="900"'),
        "attribute focal_px does not apply to a lidar error model",
    ),
    "bins-count": (
        *_edit(
            'beta_FA="0.254"/>',
            'beta_FA="0.254"><bins edges="3.9 10 28.9" P_D="0.8 0.7 0.6"/></sprt>',
        ),
        "element bins: attribute P_D has 3 values for 2 bins",
    ),
    "plm-counts": (
        *_edit('fMin="200"', 'fMin="5000"'),
        "element plm: attribute fMin 5000 exceeds fMax 1000",
    ),
    "alpha-range": (
        *_edit('<sprt alpha="0.01"', '<sprt alpha="0.5"'),
        "element sprt: attribute alpha 0.5 not in (0, 0.5)",
    ),
    "unknown-enum": (
        *_edit('gate="elliptic"', 'gate="round"'),
        "attribute gate 'round' is not one of elliptic, rectangular",
    ),
    "fov-too-few-points": (
        _edit('      <point x="28.9" y="5"/>\n      <point x="3.9" y="5"/>\n', "")[0],
        '<fov type="polygon">',
        "element fov: a field of view needs at least 3 points",
    ),
    "coordinate-not-finite": (
        *_edit('<point x="3.9" y="-5"/>', '<point x="NaN" y="-5"/>'),
        "element point: attribute x 'NaN' is not a finite number",
    ),
    "invalid-sensor-name": (
        *_edit('name="lidar"', 'name="my lidar"'),
        "element sensor: attribute name 'my lidar' is not a valid name",
    ),
    "pl-merge-angle-range": (
        _edit("  </tfm>", '    <plMerge maxAngleDeg="120"/>\n  </tfm>')[0],
        '<plMerge maxAngleDeg="120"/>',
        "element plMerge: attribute maxAngleDeg 120 not in [0, 90]",
    ),
    "future-version": (*_edit('version="1"', 'version="2"'), "only format version 1"),
    "entity-bomb": (_BOMB, " <!ENTITY lol ", "refused for safety"),
    "external-entity": (_XXE, " <!ENTITY xxe ", "refused for safety"),
}


def _expected_line(text: str, marker: str) -> int | None:
    if not marker:
        return None
    first = marker.splitlines()[0] if marker.strip() else marker
    pos = text.find(first)
    assert pos >= 0, first
    return text.count("\n", 0, pos) + 1


def broken_file(case: str, folder: Path) -> tuple[Path, int | None, str]:
    """Write a broken config; return its path, the expected line and the message part."""
    text, marker, part = BROKEN[case]
    path = folder / f"{case}.xml"
    path.write_text(text)
    return path, _expected_line(text, marker), part


@pytest.mark.parametrize("case", sorted(BROKEN))
def test_broken_file_gives_one_line_with_file_and_line(case: str, tmp_path: Path) -> None:
    path, line, part = broken_file(case, tmp_path)
    with pytest.raises(LblError) as info:
        load_vehicle_config(path)
    text = info.value.one_line()
    assert "\n" not in text
    assert part in text
    assert info.value.where is not None
    assert info.value.where.startswith(f"{path}:")
    if line is not None:
        assert info.value.where == f"{path}:{line}"


def test_external_entity_is_not_read(tmp_path: Path) -> None:
    secret = tmp_path / "secret.txt"
    secret.write_text("TOP-SECRET")
    path = tmp_path / "xxe.xml"
    path.write_text(_XXE.replace("file:///etc/passwd", secret.as_uri()))
    with pytest.raises(FormatError) as info:
        load_vehicle_config(path)
    assert "TOP-SECRET" not in info.value.one_line()


def test_missing_file_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(FormatError, match="cannot read vehicle config"):
        load_vehicle_config(tmp_path / "nope.xml")


def test_unwritable_config_raises_and_writes_nothing(tmp_path: Path) -> None:
    cfg = default_vehicle_config()
    bad = dataclasses.replace(cfg, sensors=(dataclasses.replace(cfg.sensors[0], name="a b"),))
    out = tmp_path / "bad.xml"
    with pytest.raises(ConfigError, match="attribute name 'a b'"):
        write_vehicle_config(bad, out)
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(FormatError):
        write_vehicle_config(cfg, tmp_path / "no-such-dir" / "x.xml")


# --------------------------------------------------------------------------------------------
# The dataclasses' own checks (lbl/config.py)


def _sensor(**changes: object) -> SensorConfig:
    return dataclasses.replace(default_vehicle_config().sensors[0], **changes)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("fov", "message"),
    [
        ([(0, 0), (0, 1), (1, 1), (1, 0)], "not counter-clockwise"),
        ([(0, 0), (1, 0), (0.2, 0.2), (0, 1)], "not convex"),
        ([(0, 0), (2, 0), (0, 1), (2, 1), (1, 3)], "not convex"),  # self-crossing
        ([(0, 0), (1, 0), (1, 0), (0, 1)], "not convex"),  # repeated point
        ([(0, 0), (1, 0)], "at least 3 points"),
    ],
)
def test_fov_must_be_convex_and_counter_clockwise(
    fov: list[tuple[float, float]], message: str
) -> None:
    with pytest.raises(ConfigError, match=message):
        _sensor(fov_vrf=np.array(fov, dtype=float))


def test_fov_with_collinear_points_is_accepted() -> None:
    s = _sensor(fov_vrf=np.array([(0, 0), (1, 0), (2, 0), (2, 1), (0, 1)], dtype=float))
    assert s.fov_area_m2 == pytest.approx(2.0)
    assert not s.fov_vrf.flags.writeable


def test_kinds_are_read_only() -> None:
    s = default_vehicle_config().sensors[0]
    with pytest.raises(TypeError):
        s.kinds[Kind.PL] = s.kinds[Kind.DL]  # type: ignore[index]


def test_sprt_rates_at_distance() -> None:
    p = SprtParams(
        0.7,
        0.6,
        0.3,
        distance_bins_m=(0.0, 10.0, 20.0),
        p_d_bins=(0.9, 0.5),
        beta_fa_bins=(0.1, 0.2),
    )
    p_d, beta_nt, beta_fa = p.rates_at([-5.0, 0.0, 9.99, 10.0, 25.0])
    np.testing.assert_array_equal(p_d, [0.9, 0.9, 0.9, 0.5, 0.5])
    np.testing.assert_array_equal(beta_nt, [0.6] * 5)  # no bins: the constant
    np.testing.assert_array_equal(beta_fa, [0.1, 0.1, 0.1, 0.2, 0.2])
    assert p.l0 == pytest.approx(2.0)
    assert SprtConfig().initial_llr(p) == pytest.approx(math.log(2.0))
    assert SprtConfig(l0_from_rates=False).initial_llr(p) == 0.0


@pytest.mark.parametrize(
    "kwargs",
    [
        {"distance_bins_m": (0.0, 10.0), "p_d_bins": (0.5, 0.6)},
        {"distance_bins_m": (10.0, 0.0), "p_d_bins": (0.5,)},
        {"distance_bins_m": (0.0, 10.0)},
        {"distance_bins_m": (0.0, 10.0), "p_d_bins": (1.5,)},
    ],
)
def test_sprt_bins_are_checked(kwargs: dict[str, Any]) -> None:
    with pytest.raises(ConfigError):
        SprtParams(0.7, 0.6, 0.3, **kwargs)


def test_camera_without_height_needs_a_mounting_above_the_road() -> None:
    cam = default_vehicle_config().sensor("fisheye_front")
    with pytest.raises(ConfigError, match="camera height"):
        dataclasses.replace(cam, mounting=Mounting(3.9, 0.0, 0.0))
    ok = dataclasses.replace(
        cam, mounting=Mounting(3.9, 0.0, 0.0), error_model=ErrorModel("camera", height_m=0.5)
    )
    assert ok.camera_height_m == 0.5
