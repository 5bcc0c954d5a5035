"""The pre-fit gate accepts real drives in any gear and refuses nonsense in milliseconds."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from click.testing import CliRunner
from hostile import RPM, base_drive
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from cli.main import main
from driveline_id import plausibility as gate
from driveline_id.errors import InputError
from driveline_id.pipeline import Settings, prepare_logs
from driveline_id.synthetic import DriveSpec, synthesize, write_log
from driveline_id.vehicle import load_vehicle

VEHICLE = load_vehicle(None)
MODEL = "model1+transmission_sensor_lag"      # alpha = 0.1 s: the lagging transmission speed


def _simulated(tmp_path, gear: int, seed: int, slope: float = 0.0,
               cogs: tuple[int, int, int] | None = None, duration: float = 20.0):
    spec = DriveSpec(model=MODEL, gear=gear, seed=seed, slope_percent=slope,
                     duration=duration)
    if cogs is not None:
        spec = replace(spec, engine_sensor=replace(spec.engine_sensor, cogs=cogs[0]),
                       transmission_sensor=replace(spec.transmission_sensor, cogs=cogs[1]),
                       wheel_sensor=replace(spec.wheel_sensor, cogs=cogs[2]))
    log, truth = synthesize(spec)
    assert truth["parameters"]["alpha"]["value"] == pytest.approx(0.10)
    path = tmp_path / f"g{gear}_s{seed}.csv"
    write_log(path, log)
    return path


def _gate(path, **kw):
    logs = prepare_logs([str(path)], Settings(model=MODEL, **kw), VEHICLE)
    lg = logs[0]
    return gate.check_prepared(lg.path, lg.full.t, lg.full.y, lg.full.u, lg.full.rate_hz,
                               lg.gear, VEHICLE)


@pytest.mark.parametrize("name", ["trial1.csv", "trial2.csv", "trial3.csv", "trial4.csv",
                                  "trial1.parquet"])
def test_the_sample_logs_pass(name):
    from hostile import ROOT

    m = _gate(ROOT / "data" / name)
    assert max(m.response_r2.values()) > 0.9 and m.excitation_rms > 3 * m.excitation_threshold


#: gears 1-14 with their own seeds, slopes up to 16 % where the truck can climb them,
#: and sensors with other cog counts than the vehicle config's (120, 40, 100)
SIMULATED = ([(g, 11 * g + 3, 0.0, None) for g in range(1, 15)]
             + [(1, 5, 16.0, None), (3, 8, 16.0, None), (5, 2, 16.0, None), (8, 4, 8.0, None)]
             + [(2, 9, 0.0, (60, 24, 48)), (9, 1, 0.0, (200, 80, 150)),
                (14, 6, 0.0, (30, 12, 60)), (6, 13, 5.0, (90, 60, 70))])


@pytest.mark.parametrize("gear,seed,slope,cogs", SIMULATED)
def test_simulated_drives_pass(tmp_path, gear, seed, slope, cogs):
    m = _gate(_simulated(tmp_path, gear, seed, slope, cogs))
    i_t = VEHICLE.transmission_ratio(gear)
    assert abs(m.ratio_engine_transmission / i_t - 1) < 0.03
    assert abs(m.ratio_transmission_wheel / VEHICLE.i_f - 1) < 0.03
    assert max(m.response_r2.values()) > gate.MIN_RESPONSE_R2 + 0.3


@settings(max_examples=8, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(gear=st.integers(1, 14), seed=st.integers(0, 10**6), slope=st.floats(0.0, 16.0),
       cogs=st.one_of(st.none(), st.tuples(st.integers(20, 240), st.integers(10, 120),
                                           st.integers(20, 200))))
def test_any_simulated_drive_passes(tmp_path, gear, seed, slope, cogs):
    try:
        path = _simulated(tmp_path, gear, seed, slope, cogs)
    except InputError as exc:              # the truck cannot hold that slope in that gear
        assume("outside" not in str(exc))
        raise
    _gate(path)


def test_a_drive_from_the_simulate_command_passes_without_cog_correction(tmp_path):
    out = tmp_path / "sim.csv"
    r = CliRunner().invoke(main, ["simulate", "--model", MODEL, "--gear", "10", "--seed", "4",
                                  "--duration", "20", "--slope", "2", "--out", str(out)])
    assert r.exit_code == 0, r.output
    _gate(out, cog_correction=False)


def test_gear_tolerance_is_half_the_step_to_the_next_gear():
    ratios = list(VEHICLE.i_t)
    tol = gate.gear_tolerance(ratios, 1)
    assert tol == pytest.approx(math.sqrt(16.41 / 13.23) - 1, rel=1e-9)
    assert 0.10 < tol < 0.12
    # beyond it the data are nearer another gear
    assert gate._nearest_gear(16.41 / (1 + tol) * 0.99, ratios)[0] == 2


@pytest.mark.parametrize("damage,message", [
    (lambda d: d.assign(engine_torque=d["friction_torque"]), "is constant"),
    (lambda d: d.assign(engine_speed=0.0, transmission_speed=0.0, wheel_speed=0.0),
     "the vehicle stands"),
    (lambda d: d.assign(wheel_speed=d["wheel_speed"] * RPM), "wheel_speed looks like rpm"),
    (lambda d: d.assign(gear=4), "those of gear 2, not of gear 4"),
    (lambda d: d.assign(engine_torque=np.random.default_rng(1).uniform(0, 2000, len(d))),
     "do not respond"),
])
def test_nonsense_is_refused_before_the_fit(tmp_path, damage, message):
    path = tmp_path / "bad.csv"
    damage(base_drive(2, 17)).to_csv(path, index=False)
    with pytest.raises(InputError, match=message) as exc:
        prepare_logs([str(path)], Settings(model=MODEL), VEHICLE)
    assert str(path) in str(exc.value)


def test_size_estimate_names_the_duration_that_fits():
    gate.check_size("x.csv", 600.0, 100.0, 4, 0.5)          # the README's 600 s benchmark fits
    with pytest.raises(InputError, match=r"--max-duration (\d+)") as exc:
        gate.check_size("x.csv", 4 * 3600.0, 100.0, 4, 0.5)
    longest = int(exc.value.args[0].split("--max-duration ")[1].split()[0])
    gate.check_size("x.csv", float(longest), 100.0, 4, 0.5)
    with pytest.raises(InputError):
        gate.check_size("x.csv", longest * 1.05, 100.0, 4, 0.5)


def test_max_duration_cuts_the_log(tmp_path):
    path = _simulated(tmp_path, 4, 2, duration=30.0)
    lg = prepare_logs([str(path)], Settings(model=MODEL, max_duration=12.0), VEHICLE)[0]
    assert lg.full.t[-1] - lg.full.t[0] <= 12.0
    assert any("--max-duration" in w for w in lg.warnings)
