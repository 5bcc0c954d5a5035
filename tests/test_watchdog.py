"""The solver watchdog: each rule on iteration histories, the stderr filter, Ctrl-C."""

from __future__ import annotations

import io
import os
import signal
import sys

import pytest
from hostile import base_drive

from driveline_id import watchdog as wd
from driveline_id.errors import SolverError
from driveline_id.estimate import FitOptions, fit
from driveline_id.pipeline import Settings, prepare_logs
from driveline_id.vehicle import load_vehicle

#: a converging fit (trial1.csv, model1 with sensor lag): cost per sample, violation
CONVERGING = [(0.032724, 0.292), (0.18623, 7.5e-5), (0.18693, 2.06e-6), (0.18708, 8.05e-7),
              (0.18694, 5.77e-7), (0.18692, 4.61e-8), (0.18692, 2.95e-9), (0.18692, 1.95e-12),
              (0.18692, 4.67e-14), (0.18692, 5.55e-16)]


def _feed(dog: wd.Watchdog, history) -> int | None:
    """The iteration at which ``dog`` stops on ``history``, or None."""
    for it, (cost, viol) in enumerate(history):
        if dog(it, cost, viol):
            return it
    return None


def test_a_converging_fit_is_left_alone():
    seen = []
    dog = wd.Watchdog(progress=lambda *a: seen.append(a))
    # converged, then crawling on a constant cost as Model 3 does before IPOPT accepts
    assert _feed(dog, CONVERGING + [(0.18692, 1e-14)] * 40) is None
    assert len(seen) == 50 and dog.reason is None


def test_divergence_of_the_constraint_violation():
    hist = [(0.22, 0.08)] + [(13.7, 0.017)] * 5 + [(1.4e7, 65.7)] + [(1.3e9, 636.0)]
    dog = wd.Watchdog()
    assert _feed(dog, hist) == 7
    assert "diverged" in dog.reason and "7.95e+03 times its start" in dog.reason


def test_a_violation_that_does_not_come_down():
    hist = [(596.0, 0.91)] + [(5000.0 + k, 0.1 - 1e-4 * k) for k in range(60)]
    dog = wd.Watchdog()
    assert _feed(dog, hist) == wd.STALL_ITERATIONS
    assert "no progress" in dog.reason and "constraint violation is still" in dog.reason


def test_a_wandering_cost():
    hist = [(5.0, 0.08), (4.45, 1e-7)] + [(4.48 + 0.05 * (k % 3), 1e-7) for k in range(40)]
    dog = wd.Watchdog()
    assert _feed(dog, hist) == 1 + wd.STALL_ITERATIONS
    assert "wandered between" in dog.reason
    # a nonlinear fit near its optimum bounces by 1e-4 of the cost and is left alone
    crawl = [(0.0897, 0.24), (0.0896171, 1e-10)] + [
        (0.0896171 + 1e-5 * ((k * 7) % 3), 10.0 ** -(8 + k % 4)) for k in range(120)]
    assert _feed(wd.Watchdog(), crawl) is None


def test_nan_warnings_and_non_finite_values():
    dog = wd.Watchdog()
    dog.nan_warnings = wd.NAN_EVALUATIONS
    assert dog(0, 1.0, 0.1) and "NaN or inf" in dog.reason
    dog = wd.Watchdog()
    assert dog(0, float("nan"), 0.1) and "non-finite" in dog.reason


def test_time_limit_and_the_error_it_becomes():
    dog = wd.Watchdog(max_time=1e-9)
    assert dog.ipopt_options() == {"max_wall_time": 1e-9 + wd.WALL_TIME_MARGIN}
    assert dog(0, 1.0, 0.1) and "--max-time 1e-09" in dog.reason

    def stopped():
        raise SolverError("estimation failed: IPOPT status User_Requested_Stop after 0 "
                          "iterations")

    with pytest.raises(SolverError, match=r"^estimation stopped: stopped after 0 s, the time "
                                          r"limit \(--max-time 1e-09\)") as exc:
        dog.run(stopped)
    assert "likely cause" not in str(exc.value)
    assert wd.Watchdog().ipopt_options() == {}


def test_the_warning_filter_counts_casadi_and_passes_the_rest(monkeypatch):
    out = io.StringIO()
    monkeypatch.setattr(sys, "stderr", out)
    dog = wd.Watchdog()
    with dog.quiet_warnings():
        sys.stderr.write('CasADi - 2026 WARNING("f: NaN detected for output g") [x.cpp]\n')
        sys.stderr.write("  iter   3  cost/sample ")
        sys.stderr.write("0.2\nCasADi - 2026 WARNING(\"Inf detected\")\nlast")
    assert sys.stderr is out
    assert out.getvalue() == "  iter   3  cost/sample 0.2\nlast"
    assert dog.nan_warnings == 2


def test_sigint_stops_at_the_next_iteration_and_becomes_keyboardinterrupt():
    dog = wd.Watchdog()
    previous = signal.getsignal(signal.SIGINT)
    with pytest.raises(KeyboardInterrupt), dog.interruptible():
        os.kill(os.getpid(), signal.SIGINT)
        assert dog(0, 1.0, 0.1) is True and dog.reason == "interrupted"
    assert signal.getsignal(signal.SIGINT) is previous


def test_the_watchdog_stops_a_fit_the_gate_cannot_see(tmp_path):
    """A plausible log, but an inertia held at 100 times its value: the watchdog stops it
    within a few dozen iterations."""
    path = tmp_path / "log.csv"
    base_drive(2, 23).to_csv(path, index=False)
    veh = load_vehicle(None)
    lg = prepare_logs([str(path)], Settings(), veh)[0]
    from driveline_id.pipeline import dataset

    dog = wd.Watchdog()
    opts = FitOptions(fix={"J1": 400.0}, progress=dog)
    with pytest.raises(SolverError, match="estimation stopped: (no progress|the fit "
                                          "diverged)"), dog.guard():
        dog.run(lambda: fit("model1+transmission_sensor_lag", [dataset(lg.estimation)],
                            vehicle=veh, options=opts))
    assert len(dog.history) < 60


def test_a_failed_simulation_with_given_values_does_not_advise_fix(monkeypatch, tmp_path):
    import driveline_id.pipeline as pipeline

    def failing(*args, **kwargs):
        raise SolverError("estimation failed: IPOPT status Invalid_Number_Detected after 3 "
                          "iterations; the model produced NaN/inf: fix it with --fix NAME=VALUE")

    monkeypatch.setattr(pipeline, "fit", failing)
    path = tmp_path / "log.csv"
    base_drive(2, 23).to_csv(path, index=False)
    veh = load_vehicle(None)
    lg = prepare_logs([str(path)], Settings(), veh)[0]
    with pytest.raises(SolverError) as exc:
        pipeline.evaluate("model1", {"J1": 4.0}, pipeline.dataset(lg.validation), vehicle=veh)
    text = str(exc.value)
    assert "--fix" not in text and "Invalid_Number_Detected" in text
    assert text.startswith(f"{path}: model1 with the given parameter values cannot be simulated")
