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
from cli.synth_report import discrete_lines as _discrete_lines
from cli.synth_report import schedule_lines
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


def _load(params_path: str, vehicle: str | None, out: str, ecu: dict | None = None):
    from driveline_id.params import read_params
    from driveline_id.vehicle import load_vehicle

    ecu = ecu or {}
    outputs = [("--out", out)]
    if ecu.get("gears"):
        outputs.append(("--gears", _schedule_path(out)))
    if ecu.get("export_c"):
        outputs += [("--export-c", str(Path(ecu["export_c"]) / f"drvid_{ecu['kind']}{x}"))
                    for x in (".h", ".c")]
    protect_outputs(outputs, [params_path, vehicle_file(vehicle), ecu.get("verify_on")])
    pf = read_params(params_path)
    veh = load_vehicle(vehicle if vehicle is not None else pf.vehicle)
    vpf = read_params(ecu["verify_on"]) if ecu.get("verify_on") else None
    return pf, veh, vpf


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


def _write(out: str, doc: dict) -> None:
    from driveline_id.params import write_yaml_atomic

    write_yaml_atomic(out, doc, header="drvid controller (README, drvid synth); u in Nm, "
                                       "speeds in rad/s")


def _sampled(doc: dict, design, pf, veh, vpf, ecu: dict, out: str, plot_dir, run_sims: bool,
             dt: float, design_kw: dict) -> dict:
    """The sampled controller, its checks, the schedule and the C source (nothing written)."""
    from driveline_id.synthesis import ecu as ecu_mod
    from driveline_id.synthesis import export_c, schedule

    kind = ecu["kind"]
    ctrl = ecu_mod.add_sampled(
        doc, design, kind=kind, vehicle=veh, Ts=ecu["ts"], resolution=ecu["resolution"],
        sensor_lag=ecu["sensor_lag"], pf=pf, verify_pf=vpf, run_simulations=run_sims,
        plot_dir=plot_dir, dt=dt, threshold=ecu.get("threshold", 50.0),
        split_method=ecu.get("split_method", "assumption"))
    extra: dict = {}
    if ecu.get("gears"):
        try:
            gears = schedule.parse_gears(ecu["gears"], veh.gears)
        except ValueError as exc:
            raise click.BadParameter(str(exc), param_hint="--gears") from None
        sdoc, _ = schedule.gain_schedule(
            kind, pf, veh, gears, design_kw=design_kw, Ts=ecu["ts"],
            resolution=ecu["resolution"], split_method=ecu.get("split_method", "assumption"))
        if plot_dir is not None:
            Path(plot_dir).mkdir(parents=True, exist_ok=True)
            sdoc["plots"] = [schedule.plot_schedule(Path(plot_dir) / f"{kind}_schedule.png",
                                                    sdoc)]
        extra["schedule"] = (_schedule_path(out), sdoc)
    if ecu.get("export_c"):
        extra["c"] = export_c.export_c(ctrl, ecu["export_c"],
                                       note=f" from {pf.path}, gear {doc['gear']}")
    return extra


def _write_all(out: str, doc: dict, extra: dict) -> None:
    from driveline_id.atomic import atomic_write_text
    from driveline_id.params import write_yaml_atomic

    _write(out, doc)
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


def _num(v, fmt: str = ".4g") -> str:
    if isinstance(v, (list, tuple)) and len(v) == 2:
        re, im = v
        return f"{re:{fmt}}" if im == 0 else f"{re:{fmt}} {'+-'} {abs(im):{fmt}}i"
    if isinstance(v, float) and math.isinf(v):
        return "inf"
    return f"{v:{fmt}}"


def _poles(values, fmt: str = ".4g") -> str:
    out, seen = [], set()
    for v in values:
        if isinstance(v, list):
            key = (v[0], abs(v[1]))
            if key in seen:
                continue
            seen.add(key)
        out.append(_num(v, fmt))
    return ", ".join(out)


def _vec(v, fmt: str = ".5g") -> str:
    return "(" + ", ".join(f"{x:{fmt}}" for x in v) + ")"


def _margins(m: dict) -> str:
    gm = m["gain_margin"]
    gms = "inf" if math.isinf(gm) else f"{gm:.3g}"
    at0 = " (at omega = 0)" if m.get("gain_margin_frequency_rad_s") == 0.0 else ""
    return f"phase {m['phase_margin_deg']:.1f} deg, gain {gms}{at0}"


def _header(doc: dict, title: str) -> list[str]:
    op = doc["operating_point"]
    r = doc["ratios"]
    return [
        f"{title}, gear {doc['gear']}, from {doc['params_file']} ({doc['model']}; design on "
        f"Model 1, i = i_t i_f = {r['i_t']:g} * {r['i_f']:g} = {r['i']:.5g})",
        f"  operating point: wheel speed {op['wheel_speed']:g} rad/s, load {op['load']:g} Nm "
        f"-> x0 = {_vec(op['x0'], '.4g')}, u0 = {op['u0']:.4g} Nm",
    ]


def _common_tail(doc: dict, out: str) -> list[str]:
    obs = doc["observer"]
    mo = doc["margins_other_sensor"]
    lines = [
        f"  observer (LTR, {obs['sensor']} speed sensor, rho = {obs['rho']:g}"
        f"{', with load estimator' if obs['load_estimator'] else ''}): "
        f"poles {_poles(obs['poles'])}",
        f"  margins of F_y G: {_margins(doc['margins'])}   "
        f"[{mo['sensor']} sensor, rho = {mo['rho']:g}: {_margins(mo)}]",
        f"  closed-loop poles: {_poles(doc['closed_loop_poles'])}",
        f"  open-loop poles: {_poles(doc['open_loop_poles'])};  zeros of G_um: "
        f"{_poles(doc['open_loop_zeros']['G_um'])}",
    ]
    return lines


def _footer(doc: dict, out: str) -> list[str]:
    lines = _discrete_lines(doc)
    lines += [f"  warning: {w}" for w in doc.get("warnings") or []]
    m3 = doc["figures"].get("model3_plant")
    if doc["figures"]["simulations"] and m3 is None:
        lines.append("  (no Model 3 simulation: the params are not Model 3 and the vehicle's "
                     "physical set has no clutch data)")
    plots = doc["figures"]["plots"]
    if plots:
        lines.append(f"  plots: {len(plots)} PNG in {Path(plots[0]).parent}")
    lines.append(f"  wrote {out}")
    return lines


def _speed_summary(doc: dict, out: str) -> str:
    g = doc["gains"]
    d = doc["design"]
    lines = _header(doc, "Speed controller (chapter 5)")
    lines += [
        f"  design: eta = {d['eta']:g}, alpha = {d['alpha']:g}, beta_l = {d['beta_l']:g}",
        "  control law: u = K0 x30 + Kr r + Kl beta_l l - Kx x_hat",
        f"    Kx = {_vec(g['Kx'])}   K0 = {g['K0']:.5g}   Kr = {g['Kr']:.5g}   "
        f"Kl = {g['Kl']:.5g}",
    ]
    lines += _common_tail(doc, out)
    for k, v in doc["output_ratio"].items():
        lines.append(f"  G_w/m {k.replace('_', ' ')}: static {v['static_gain']:.4g} (= 1/i), "
                     f"peak x{v['peak_over_static']:.3g} at {v['peak_frequency_rad_s']:.3g} rad/s")
    sims = doc["figures"]["simulations"]
    if sims:
        sc = doc["figures"]["scenario"]
        lines.append(
            f"  Example 5.1: {sc['w0']:g} -> {sc['r']:g} rad/s at t = {sc['t_step']:g} s, "
            f"l = {sc['load']:g} Nm, load impulse {sc['impulse_height']:g} Nm for "
            f"{sc['impulse_width']:g} s at t = {sc['t_impulse']:g} s, u in "
            f"[{doc['limits']['u_min']:g}, {doc['limits']['u_max']:g}] Nm")
        lines.append(f"    {'plant':7} {'run':22} {'rise s':>7} {'overshoot %':>11} "
                     f"{'stat.err':>9} {'oscill.':>8} {'impulse':>8}")
        for pl, rr in sims.items():
            for n, f in rr.items():
                lines.append(
                    f"    {pl:7} {n:22} {f['rise_time_s']:7.3f} {f['overshoot_percent']:11.1f} "
                    f"{f['stationary_error_rad_s']:9.4f} {f['oscillation_amplitude_rad_s']:8.4f} "
                    f"{f.get('impulse_peak_deviation_rad_s', math.nan):8.4f}")
        lines.append("    (speeds in rad/s: stationary error r - w, wheel-speed oscillation "
                     "amplitude after the step, peak deviation after the impulse)")
    lines += _footer(doc, out)
    return "\n".join(lines)


def _shift_summary(doc: dict, out: str) -> str:
    g = doc["gains"]
    d = doc["design"]
    tz = doc["transmission_torque"]
    sc_ = doc["shift_condition"]
    lines = _header(doc, "Gear-shift controller (chapter 6)")
    lines += [
        f"  design: eta = {d['eta']:g}, alpha = {d['alpha']:g}, transmission split "
        f"{d['transmission_split']} (J_m + J_t1 = {tz['J_m_plus_J_t1']:.5g} kg m^2, "
        f"b_t1 = {tz['b_t1']:.4g} Nm s/rad)",
        f"  transmission torque z = M x + D u (6.8): M = {_vec(tz['M'])}, D = {tz['D']:.5g}",
        f"  undamped condition (6.39): u_shift = {sc_['mu_x']:.5g} theta_w' + "
        f"({sc_['mu_l']:.5g}) l",
        "  control law: u = K0 x30 + Kl l - Kx x_hat",
        f"    Kx = {_vec(g['Kx'])}   K0 = {g['K0']:.5g}   Kl = {g['Kl']:.5g}",
    ]
    lines += _common_tail(doc, out)
    sims = doc["figures"]["simulations"]
    if sims:
        sc = doc["figures"]["scenario"]
        th = doc["figures"]["threshold_Nm"]
        lines.append(
            f"  Example 6.1: {sc['w0']:g} rad/s, l = {sc['load']:g} Nm, shift commanded at "
            f"t = {sc['t_shift']:g} s; time until |z| stays below {th:g} Nm and wheel speed "
            f"lost meanwhile")
        lines.append(f"    {'plant':7} {'run':28} {'shift s':>8} {'lost rad/s':>10} "
                     f"{'z(cmd) Nm':>9} {'u range Nm':>16}")
        for pl, rr in sims.items():
            for n, f in rr.items():
                lines.append(
                    f"    {pl:7} {n:28} {f['shift_time_s']:8.3f} {f['speed_lost_rad_s']:10.4f} "
                    f"{f['z_at_command_Nm']:9.1f} "
                    f"{f['min_torque_Nm']:7.0f}..{f['max_torque_Nm']:<7.0f}")
    lines += _footer(doc, out)
    return "\n".join(lines)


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
    from driveline_id.synthesis.speed import synthesise_speed

    ecu = dict(kind="speed", ts=ts, resolution=torque_resolution, export_c=export_c,
               verify_on=verify_on, sensor_lag=sensor_lag, gears=gears)
    pf, veh, vpf = _load(params, vehicle, out, ecu)
    try:
        doc, design, _ = synthesise_speed(
            pf, veh, gear=gear, eta=eta, alpha=alpha, beta_l=beta_l, sensor=sensor, rho=rho,
            wheel_speed=wheel_speed, load=load, reference=reference,
            load_estimator=load_estimator, load_noise=load_noise, run_simulations=not no_sim,
            plot_dir=_plot_dir(out, plot_dir, no_plots), dt=dt)
        design_kw = dict(eta=eta, alpha=alpha, beta_l=beta_l, sensor=sensor, rho=rho,
                         wheel_speed=wheel_speed, load=load, load_estimator=load_estimator,
                         load_noise=load_noise)
        extra = _sampled(doc, design, pf, veh, vpf, ecu, out, _plot_dir(out, plot_dir, no_plots),
                         not no_sim, dt, design_kw)
    except ValueError as exc:
        raise ConfigError(f"params file {params}: {exc}") from None
    _write_all(out, doc, extra)
    if not quiet:
        click.echo(_speed_summary(doc, out))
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
    from driveline_id.synthesis.gearshift import synthesise_gearshift

    ecu = dict(kind="gearshift", ts=ts, resolution=torque_resolution, export_c=export_c,
               verify_on=verify_on, sensor_lag=sensor_lag, gears=gears, threshold=threshold,
               split_method=split_method)
    pf, veh, vpf = _load(params, vehicle, out, ecu)
    try:
        doc, design, _ = synthesise_gearshift(
            pf, veh, gear=gear, eta=eta, alpha=alpha, sensor=sensor, rho=rho,
            wheel_speed=wheel_speed, load=load, threshold=threshold, split_method=split_method,
            load_estimator=load_estimator, load_noise=load_noise, run_simulations=not no_sim,
            plot_dir=_plot_dir(out, plot_dir, no_plots), dt=dt)
        design_kw = dict(eta=eta, alpha=alpha, sensor=sensor, rho=rho, wheel_speed=wheel_speed,
                         load=load, load_estimator=load_estimator, load_noise=load_noise)
        extra = _sampled(doc, design, pf, veh, vpf, ecu, out, _plot_dir(out, plot_dir, no_plots),
                         not no_sim, dt, design_kw)
    except ValueError as exc:
        raise ConfigError(f"params file {params}: {exc}") from None
    _write_all(out, doc, extra)
    if not quiet:
        click.echo(_shift_summary(doc, out))
        _echo_extra(extra)
