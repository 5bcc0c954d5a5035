"""``drvid synth``: speed and gear-shift controllers from a params file (chapters 5-6)."""

from __future__ import annotations

import math
from pathlib import Path

import click

from cli.common import (
    handle_errors,
    protect_outputs,
    vehicle_file,
    vehicle_option,
    verbosity_options,
)
from cli.synth_report import schedule_lines, shift_summary, speed_summary
from driveline_id.errors import ConfigError

_SENSOR = click.Choice(["engine", "wheel"])
_POS = click.FloatRange(min=0.0, min_open=True)


class _LagType(click.ParamType):
    """``auto`` or a time constant >= 0 s."""

    name = "auto|SECONDS"

    def convert(self, value, param, ctx):
        if value in (None, "auto"):
            return "auto"
        try:
            v = float(value)
        except (TypeError, ValueError):
            self.fail(f"{value!r} is neither 'auto' nor a number of seconds", param, ctx)
        if not (math.isfinite(v) and v >= 0):
            self.fail(f"{value!r} must be >= 0 s", param, ctx)
        return v


_LAG = _LagType()


def _load(params_path: str, vehicle: str | None, out: str, ecu: dict):
    """Refuse outputs that would overwrite inputs, then read the params (as a
    :class:`driveline_id.api.Model`), the vehicle config and the --verify-on params."""
    from driveline_id.api import read_params as read_model
    from driveline_id.params import read_params
    from driveline_id.vehicle import load_vehicle

    outputs = [("--out", out)]
    if ecu.get("gears"):
        outputs.append(("--gears", _schedule_path(out)))
    if ecu.get("export_c"):
        outputs += [("--export-c", str(Path(ecu["export_c"]) / f"drvid_{ecu['kind']}{x}"))
                    for x in (".h", ".c")]
    protect_outputs(outputs, [params_path, vehicle_file(vehicle), ecu.get("verify_on")])
    model = read_model(params_path)
    pf = model.params_file
    veh = load_vehicle(vehicle if vehicle is not None else pf.vehicle)
    vpf = read_params(ecu["verify_on"]) if ecu.get("verify_on") else None
    return model, veh, vpf


def _schedule_path(out: str) -> str:
    p = Path(out)
    return str(p.with_name(p.stem + "_schedule.yaml"))


def _plot_dir(out: str, plot_dir: str | None, no_plots: bool) -> Path | None:
    if no_plots:
        return None
    if plot_dir is not None:
        return Path(plot_dir)
    p = Path(out)
    return p.with_name(p.stem + "_plots")


def _synthesise(params: str, vehicle: str | None, out: str, ecu: dict, run: dict,
                design_kw: dict) -> tuple[dict, dict]:
    """The controller by :func:`driveline_id.api.synth_speed` or ``synth_gearshift``, then
    its gain schedule (--gears) and C source (--export-c); nothing written.

    ``run`` holds what the design shares with the API's keywords (gear, simulations,
    plots, dt, and for the speed controller the reference), ``design_kw`` the design
    weights and operating point every gear of the schedule is designed with."""
    from driveline_id.api import synth_gearshift, synth_speed

    model, veh, vpf = _load(params, vehicle, out, ecu)
    kind = ecu["kind"]
    shift = ({"threshold": ecu["threshold"], "split_method": ecu["split_method"]}
             if kind == "gearshift" else {})
    api = synth_speed if kind == "speed" else synth_gearshift
    ctrl = api(model, run.pop("gear"), vehicle=veh, ts=ecu["ts"],
               torque_resolution=ecu["resolution"], sensor_lag=ecu["sensor_lag"],
               verify_on=vpf, **shift, **run, **design_kw)
    try:
        extra = _extras(ctrl, model.params_file, veh, ecu, out, run["plot_dir"], design_kw)
    except ValueError as exc:
        raise ConfigError(f"params file {params}: {exc}") from None
    return ctrl.document, extra


def _extras(ctrl, pf, veh, ecu: dict, out: str, plot_dir, design_kw: dict) -> dict:
    """The gain schedule (--gears) and the C source (--export-c) of a controller."""
    from driveline_id.synthesis import export_c, schedule

    kind = ecu["kind"]
    extra: dict = {}
    if ecu.get("gears"):
        try:
            gears = schedule.parse_gears(ecu["gears"], veh.gears)
        except ValueError as exc:
            raise click.BadParameter(str(exc), param_hint="--gears") from None
        sdoc = schedule.schedule_with_plot(
            kind, pf, veh, gears, design_kw=design_kw, Ts=ecu["ts"],
            resolution=ecu["resolution"], split_method=ecu.get("split_method", "assumption"),
            plot_dir=plot_dir)
        extra["schedule"] = (_schedule_path(out), sdoc)
    if ecu.get("export_c"):
        extra["c"] = export_c.export_c(ctrl.sampled, ecu["export_c"],
                                       note=f" from {pf.path}, gear {ctrl.document['gear']}")
    return extra


def _write_all(out: str, doc: dict, extra: dict) -> None:
    from driveline_id.api.synth import HEADER
    from driveline_id.atomic import atomic_write_text
    from driveline_id.params import write_yaml_atomic

    write_yaml_atomic(out, doc, header=HEADER)
    if "schedule" in extra:
        path, sdoc = extra["schedule"]
        write_yaml_atomic(path, sdoc, header="drvid controller schedule (drvid synth --gears); "
                                             "u in Nm, speeds in rad/s")
    for path, text in extra.get("c", ()):
        atomic_write_text(path, text, make_dirs=True)


def _echo_extra(extra: dict) -> None:
    if "c" in extra:
        click.echo("  C99 controller: " + ", ".join(str(p) for p, _ in extra["c"]))
    if "schedule" in extra:
        path, sdoc = extra["schedule"]
        click.echo("\n".join(schedule_lines(sdoc, path)))


def _common_options(kind: str):
    """The options both designs share; ``kind`` names the default output files."""
    return lambda func: _with_options(func, kind)


def _with_options(func, kind: str):
    opts = [
        click.argument("params", required=False, default="params.yaml",
                       type=click.Path(dir_okay=False)),
        click.option("--gear", type=click.IntRange(1, 99), default=None,
                     help="Gear to design for; must be the params' gear unless the params "
                          "have a physical set [default: the params' gear]."),
        click.option("--sensor", type=_SENSOR, default="engine", show_default=True,
                     help="Observer sensor: engine speed (4.11) or wheel speed (4.12)."),
        click.option("--rho", type=_POS, default=None,
                     help="LTR parameter of W = rho B B^T (5.31) [default: the thesis's "
                          "value for the sensor]."),
        click.option("--alpha", type=_POS, default=1e-4, show_default=True,
                     help="Pole -alpha of the reference models r1, r2 (5.13)-(5.14), 1/s."),
        click.option("--load", "load", type=float, default=None,
                     help="Load l of the operating point, Nm [default: the params' load, "
                          "else 3000]."),
        click.option("--load-estimator", is_flag=True,
                     help="Estimate the load in the observer (5.48)-(5.53)."),
        click.option("--load-noise", type=_POS, default=2000.0, show_default=True,
                     help="Load random-walk intensity of the load estimator relative to "
                          "rho (W_ll = load_noise rho), 1/s^2."),
        vehicle_option,
        click.option("--out", default=f"controller_{kind}.yaml", show_default=True,
                     type=click.Path(dir_okay=False),
                     help="Controller YAML to write (one default name per design, so that "
                          "the speed and the gear-shift designs do not replace each other)."),
        click.option("--plot-dir", default=None, type=click.Path(file_okay=False),
                     help="Folder for the PNG plots [default: <out>_plots next to --out]."),
        click.option("--no-plots", is_flag=True, help="Write no plots."),
        click.option("--no-sim", is_flag=True, help="Skip the simulations (design only)."),
        click.option("--dt", type=_POS, default=1e-3, show_default=True,
                     help="RK4 step of the closed-loop simulations, s."),
        click.option("--ts", type=click.FloatRange(0.0, 1.0, min_open=True), default=0.01,
                     show_default=True,
                     help="Sampling time of the ECU controller, s: the observer, state "
                          "feedback and load estimator sampled (ZOH plant, sampled LQ and "
                          "Kalman filter); written as 'discrete:' in --out."),
        click.option("--torque-resolution", type=click.FloatRange(min=0.0), default=1.0,
                     show_default=True,
                     help="Resolution of the sampled controller's torque request, Nm "
                          "(0: no rounding)."),
        click.option("--export-c", "export_c", type=click.Path(file_okay=False), default=None,
                     metavar="DIR",
                     help=f"Write the sampled controller as C99 drvid_{kind}.h/.c into DIR."),
        click.option("--verify-on", "verify_on", type=click.Path(dir_okay=False), default=None,
                     metavar="PARAMS",
                     help="Check the sampled controller in closed loop on the plant of this "
                          "params file (any model and effects, e.g. the one diagnose wrote), "
                          "beside the nominal design."),
        click.option("--sensor-lag", type=_LAG, default="auto", show_default=True,
                     help="Lag 1/(1 + alpha s) on the controller's sensor for the margins and "
                          "--verify-on, s; auto: the alpha of transmission_sensor_lag in the "
                          "--verify-on params (else in PARAMS), none if neither has it."),
        click.option("--gears", default=None, metavar="RANGE",
                     help="Also design every gear of RANGE (e.g. 1-14 or 1,7,14) from the "
                          "physical set: table, plot, <out>_schedule.yaml."),
        verbosity_options,
    ]
    for o in reversed(opts):
        func = o(func)
    return func


@click.group()
def synth() -> None:
    """Design controllers from a params file: speed control with active damping and RQV
    feel (chapter 5), gear-shift control driving the transmission torque to zero
    (chapter 6). Both write a drvid.controller/2 YAML (with the sampled controller for
    an ECU) and PNG plots."""


@synth.command("speed")
@_common_options("speed")
@click.option("--eta", type=_POS, default=5e-8, show_default=True,
              help="Control weight eta of the criterion (5.6).")
@click.option("--beta", "beta_l", type=click.FloatRange(0.0, 1.0), default=0.0,
              show_default=True,
              help="RQV feel beta_l (5.26): 0 leaves the load uncompensated (RQV-like "
                   "stationary error), 1 compensates it fully.")
@click.option("--wheel-speed", type=_POS, default=2.0, show_default=True,
              help="Wheel speed x30 of the operating point, rad/s (Example 5.1).")
@click.option("--reference", type=_POS, default=None,
              help="Reference after the step, rad/s [default: wheel speed + 0.3].")
@handle_errors
def speed(params, gear, sensor, rho, alpha, load, load_estimator, load_noise, vehicle, out,
          plot_dir, no_plots, no_sim, dt, ts, torque_resolution, export_c, verify_on, sensor_lag,
          gears, quiet, eta, beta_l, wheel_speed, reference) -> None:
    """LQG/LTR speed controller with active damping and RQV feel (chapter 5).

    Reads PARAMS (default params.yaml), designs the LQ gains of (5.6) with the
    observer, reports margins, poles and zeros, simulates Example 5.1 (RQV with
    K_p = 8, 25, 85 against LQG, on Model 1 and Model 3) and writes --out.

    \b
    Examples:
      drvid synth speed --gear 1
      drvid synth speed configs/thesis_example.params.yaml --sensor wheel
      drvid synth speed params.yaml --beta 0.5 --out speed.yaml --no-plots
      drvid synth speed configs/thesis_example.params.yaml --ts 0.05 --export-c ecu/
      drvid synth speed params.yaml --verify-on diagnosis_params.yaml
      drvid synth speed configs/thesis_example.params.yaml --gears 1-14 --no-sim
    """
    ecu = dict(kind="speed", ts=ts, resolution=torque_resolution, export_c=export_c,
               verify_on=verify_on, sensor_lag=sensor_lag, gears=gears)
    design_kw = dict(eta=eta, alpha=alpha, beta_l=beta_l, sensor=sensor, rho=rho,
                     wheel_speed=wheel_speed, load=load, load_estimator=load_estimator,
                     load_noise=load_noise)
    run = dict(gear=gear, reference=reference, run_simulations=not no_sim,
               plot_dir=_plot_dir(out, plot_dir, no_plots), dt=dt)
    doc, extra = _synthesise(params, vehicle, out, ecu, run, design_kw)
    _write_all(out, doc, extra)
    if not quiet:
        click.echo(speed_summary(doc, out))
        _echo_extra(extra)


@synth.command("gearshift")
@_common_options("gearshift")
@click.option("--eta", type=_POS, default=0.03, show_default=True,
              help="Control weight eta of the gear-shift criterion (6.40).")
@click.option("--wheel-speed", type=_POS, default=3.0, show_default=True,
              help="Wheel speed at the shift command, rad/s (Example 6.1).")
@click.option("--threshold", type=_POS, default=50.0, show_default=True,
              help="|z| in Nm below which the shift condition counts as reached.")
@click.option("--split", "split_method", type=click.Choice(["assumption", "physical"]),
              default="assumption", show_default=True,
              help="J_m + J_t1 and b_t1 for (6.8): Assumption 6.1 with (6.19)-(6.20), or "
                   "the vehicle's physical set.")
@handle_errors
def gearshift(params, gear, sensor, rho, alpha, load, load_estimator, load_noise, vehicle, out,
              plot_dir, no_plots, no_sim, dt, ts, torque_resolution, export_c, verify_on,
              sensor_lag, gears, quiet, eta, wheel_speed, threshold, split_method) -> None:
    """Gear-shift controller: transmission torque to zero with active damping (chapter 6).

    Reads PARAMS (default params.yaml), models the transmission torque (6.8),
    designs the LQ gains of the gear-shift criterion (6.40) with the observer,
    simulates Example 6.1 (plain, with initial oscillations, with a load impulse)
    against the undamped condition (6.39) and unconstrained damping (6.34), and
    writes --out.

    \b
    Examples:
      drvid synth gearshift --gear 1
      drvid synth gearshift configs/thesis_example.params.yaml --threshold 10
      drvid synth gearshift params.yaml --sensor wheel --out shift.yaml
      drvid synth gearshift configs/thesis_example.params.yaml --ts 0.02 --export-c ecu/
      drvid synth gearshift params.yaml --verify-on diagnosis_params.yaml --threshold 10
    """
    ecu = dict(kind="gearshift", ts=ts, resolution=torque_resolution, export_c=export_c,
               verify_on=verify_on, sensor_lag=sensor_lag, gears=gears, threshold=threshold,
               split_method=split_method)
    design_kw = dict(eta=eta, alpha=alpha, sensor=sensor, rho=rho, wheel_speed=wheel_speed,
                     load=load, load_estimator=load_estimator, load_noise=load_noise)
    run = dict(gear=gear, run_simulations=not no_sim,
               plot_dir=_plot_dir(out, plot_dir, no_plots), dt=dt)
    doc, extra = _synthesise(params, vehicle, out, ecu, run, design_kw)
    _write_all(out, doc, extra)
    if not quiet:
        click.echo(shift_summary(doc, out))
        _echo_extra(extra)
