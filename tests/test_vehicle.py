"""Vehicle config: the thesis truck's data, helpers, and validation of every key."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import yaml
from click.testing import CliRunner

from cli.main import main
from driveline_id.errors import ConfigError
from driveline_id.models import build_model
from driveline_id.vehicle import load_vehicle

#: the parameter set that reproduces the thesis's printed examples (gear 1)
REF = Path(__file__).resolve().parents[1] / "configs" / "thesis_example.params.yaml"


def test_default_vehicle_is_the_thesis_truck():
    v = load_vehicle()
    assert (v.truck["r_w"], v.truck["m"], v.truck["A_a"], v.truck["c_w"]) == (0.52, 24000, 9, 0.6)
    assert len(v.i_t) == 14 and v.i_t[0] == 16.41 and v.i_t[-1] == 1.0 and v.i_f == 3.63
    assert v.lumped_ratio(1) == pytest.approx(59.5683)
    assert (v.limits["u_min"], v.limits["u_max"]) == (-300, 2300)
    assert v.columns["engine_speed"].column == "engine_speed"


def test_load_and_slope_are_inverse():
    v = load_vehicle()
    # l = r_w m (c_r1 + g sin(alpha))
    flat = v.load_from_slope(0.0)
    assert flat == pytest.approx(0.52 * 24000 * v.truck["c_r1"])
    for slope in (-8.0, 0.0, 2.0, 16.0):
        assert v.slope_from_load(v.load_from_slope(slope)) == pytest.approx(slope, abs=1e-9)
    alpha = math.atan(0.16)
    assert v.load_from_slope(16.0) == pytest.approx(
        0.52 * 24000 * (v.truck["c_r1"] + 9.81 * math.sin(alpha)))


def test_gear1_lumped_values_match_the_thesis_example_set():
    ref = yaml.safe_load(REF.read_text())["parameters"]
    d = build_model("model1", gear=1).default_values()
    for name in ("J1", "J2", "k", "c", "b1", "b2"):
        assert d[name] == pytest.approx(ref[name]["value"], rel=2e-3), name


def _write(tmp_path, mutate):
    doc = yaml.safe_load((Path(__file__).resolve().parents[1] / "configs"
                          / "scania_144l530.yaml").read_text())
    mutate(doc)
    p = tmp_path / "truck.yaml"
    p.write_text(yaml.safe_dump(doc))
    return p


@pytest.mark.parametrize("mutate, words", [
    (lambda d: d["physical"].update(J_x=1.0), ["unknown key physical.J_x", "truck.yaml"]),
    (lambda d: d["truck"].pop("m"), ["missing key truck.m", "truck.yaml"]),
    (lambda d: d["truck"].update(r_w="big"), ["truck.r_w", "must be a number"]),
    (lambda d: d.update(colour="red"), ["unknown key 'colour'"]),
    (lambda d: d["ratios"].update(i_t=[16.41, "x"]), ["ratios.i_t[1]"]),
    (lambda d: d["limits"].update(u_min=3000.0), ["u_min must be below"]),
    (lambda d: d["columns"].update(engine_speed={"column": "n", "unit": "furlong"}),
     ["engine_speed.unit", "rpm"]),
    (lambda d: d["sensors"].update(wheel_speed={"cogs": -3}), ["sensors.wheel_speed.cogs"]),
])
def test_bad_config_names_key_and_file(tmp_path, mutate, words):
    p = _write(tmp_path, mutate)
    with pytest.raises(ConfigError) as exc:
        load_vehicle(p)
    for w in words:
        assert w in str(exc.value)


def test_unknown_vehicle_name_lists_the_bundled_ones():
    with pytest.raises(ConfigError) as exc:
        load_vehicle("volvo_fh16")
    assert "scania_144l530" in str(exc.value)


def test_cli_help_lists_subcommands_and_version():
    r = CliRunner().invoke(main, ["--help"])
    assert r.exit_code == 0
    for cmd in ("inspect", "simulate", "fit", "validate", "synth", "fit-batch", "summarize"):
        assert cmd in r.output
    r = CliRunner().invoke(main, ["--version"])
    assert r.exit_code == 0 and "0.1.0" in r.output
