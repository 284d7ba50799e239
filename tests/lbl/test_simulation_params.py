"""The simulator's parameter tree: defaults, JSON round trip, validation."""

from __future__ import annotations

import dataclasses
import json

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lbl.errors import ConfigError
from lbl.simulation.params import (
    GnssParams,
    SensorSimParams,
    SimParams,
    params_from_dict,
    params_to_dict,
)


def test_defaults_round_trip_through_json() -> None:
    data = json.loads(json.dumps(params_to_dict(SimParams())))
    assert params_from_dict(SimParams, data) == SimParams()


def test_every_parameter_is_documented() -> None:
    def walk(cls: type) -> None:
        doc = cls.__doc__ or ""
        for f in dataclasses.fields(cls):
            assert f.name in doc or f.name.split("_")[0] in doc, f"{cls.__name__}.{f.name}"
            factory = f.default_factory
            default = factory() if factory is not dataclasses.MISSING else f.default
            if dataclasses.is_dataclass(default):
                walk(type(default))

    walk(SimParams)


@settings(max_examples=30, deadline=None)
@given(
    sigma=st.floats(0.0, 10.0),
    tau=st.floats(0.1, 1000.0),
    jump=st.tuples(st.floats(0.0, 5.0), st.floats(5.0, 20.0)),
    weather=st.sampled_from(["dry", "wet", "rain"]),
)
def test_partial_dicts_override_only_their_keys(
    sigma: float, tau: float, jump: tuple[float, float], weather: str
) -> None:
    data = {
        "weather": weather,
        "gnss": {"sigma_m": sigma, "tau_s": tau, "multipath_jump_m": list(jump)},
    }
    p = params_from_dict(SimParams, json.loads(json.dumps(data)))
    assert p.weather == weather
    assert p.gnss == dataclasses.replace(
        GnssParams(), sigma_m=sigma, tau_s=tau, multipath_jump_m=jump
    )
    assert p.sensors == SensorSimParams()
    assert params_from_dict(SimParams, params_to_dict(p)) == p


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"gnss": {"sigmaa_m": 1.0}}, "unknown simulation parameter gnss.sigmaa_m"),
        ({"gnss": {"sigma_m": "big"}}, "gnss.sigma_m"),
        ({"gnss": {"multipath_jump_m": [5.0, 1.0]}}, "multipath_jump_m"),
        ({"weather": "snow"}, "unknown weather"),
        ({"sensors": {"partial_dash": "maybe"}}, "partial_dash"),
        ({"sensors": {"p_d_override": {"lidar": 0.5}}}, "sensor/KIND"),
        ({"route": 3}, "must be an object"),
    ],
)
def test_bad_parameters_are_one_line_errors(data: dict[str, object], message: str) -> None:
    with pytest.raises(ConfigError, match=message) as exc:
        params_from_dict(SimParams, data, where="sim.json")
    assert "\n" not in exc.value.one_line()
    assert "sim.json" in exc.value.one_line() or "weather" in message


def test_weather_presets_order_front_camera_effects() -> None:
    w = SimParams().weather_presets
    assert w.dry.front.p_d_factor > w.wet.front.p_d_factor > w.rain.front.p_d_factor
    assert w.dry.front.clutter_factor < w.wet.front.clutter_factor < w.rain.front.clutter_factor
    assert w.rain.front.p_d_factor < w.rain.other.p_d_factor
