"""What ``drvid synth`` prints: the design, the sampled controller, its verification and the
gain schedule."""

from __future__ import annotations

import math
from pathlib import Path


def _g(v, fmt: str = ".3g") -> str:
    if v is None:
        return "-"
    if isinstance(v, float) and math.isinf(v):
        return "inf"
    if isinstance(v, float) and math.isnan(v):
        return "nan"
    return f"{v:{fmt}}"


def margins_text(m: dict) -> str:
    """``phase P deg, gain G, delay D ms`` of a margins dict."""
    return (f"phase {m['phase_margin_deg']:.1f} deg, gain {_g(m['gain_margin'])}, delay "
            f"{_g(1e3 * m['delay_margin_s'], '.0f')} ms" + ("" if m["stable"] else " UNSTABLE"))


def discrete_lines(doc: dict) -> list[str]:
    """Lines on the ``discrete`` section (empty without one)."""
    d = doc.get("discrete")
    if not d:
        return []
    g = d["gains"]
    lp = d["loop"]
    ts = f"{d['Ts'] * 1e3:g} ms"
    kr = f"   Kr = {g['Kr']:.5g}" if "Kr" in g else ""
    lines = [
        f"  sampled controller (Ts = {ts}; ZOH plant, sampled LQ and Kalman filter, current "
        f"form; u in [{d['limits']['u_min']:g}, {d['limits']['u_max']:g}] Nm, resolution "
        f"{d['torque_resolution_Nm']:g} Nm):",
        "    Kx = (" + ", ".join(f"{x:.5g}" for x in g["Kx"]) + f"){kr}   K0 = {g['K0']:.5g}"
        f"   Kl = {g['Kl']:.5g}",
        f"    margins: continuous {margins_text(lp['continuous'])}; sampled "
        f"{margins_text(lp['sampled'])}",
        f"    lost by sampling: {lp['lost_by_sampling']['phase_margin_deg']:.2f} deg, "
        f"{1e3 * lp['lost_by_sampling']['delay_margin_s']:.1f} ms of delay margin",
    ]
    if lp["sensor_lag_s"] > 0:
        lines += [
            f"    with a {lp['sensor_lag_s']:g} s sensor lag on the measured speed: continuous "
            f"{margins_text(lp['continuous_with_lag'])}; sampled "
            f"{margins_text(lp['sampled_with_lag'])}",
            f"    lost by the sensor lag: {lp['lost_by_sensor_lag']['phase_margin_deg']:.2f} deg "
            f"(sampled loop)"]
    sc = d.get("step_check")
    if sc:
        if "relative_to_step" in sc:
            lines.append(
                f"    step check on the nominal plant: largest wheel-speed difference to the "
                f"continuous design {sc['max_wheel_speed_difference_rad_s']:.3g} rad/s = "
                f"{100 * sc['relative_to_step']:.2f} % of the step")
        else:
            lines.append(
                f"    shift check on the nominal plant: largest transmission-torque difference "
                f"to the continuous design {sc['max_transmission_torque_difference_Nm']:.3g} Nm"
                f" = {100 * sc['relative_to_torque_at_command']:.2f} % of z at the command")
    if "verification" in d:
        lines += verification_lines(doc["kind"], d["verification"])
    return lines


def verification_lines(kind: str, v: dict) -> list[str]:
    """The verification table: nominal design, sampled on nominal, sampled on the plant."""
    lag = (f"sensor lag {v['sensor_lag_s']:g} s on the {v['sensor_lag_on'].replace('_', ' ')}"
           if v["sensor_lag_s"] > 0 else "no sensor lag")
    lines = [f"  verification on {v['params_file']} ({v['model']}; {lag}; torque resolution "
             f"{v['torque_resolution_Nm']:g} Nm, RK4 step {1e3 * v['rk4_step_s']:g} ms):"]
    runs = v["runs"]
    if kind == "speed":
        lines.append(f"    {'run':20} {'rise s':>7} {'overshoot %':>11} {'oscill.':>8} "
                     f"{'residual':>9} {'impulse':>8} {'stat.err':>9}")
        for n, f in runs.items():
            lines.append(
                f"    {n:20} {f['rise_time_s']:7.3f} {f['overshoot_percent']:11.1f} "
                f"{f['oscillation_amplitude_rad_s']:8.4f} {f['residual_oscillation_rad_s']:9.5f} "
                f"{f.get('impulse_peak_deviation_rad_s', math.nan):8.4f} "
                f"{f['stationary_error_rad_s']:9.4f}")
        lines.append("    (rad/s; oscill.: half the largest swing after the step; residual: half "
                     "the peak-to-peak in the 2 s before the impulse)")
    else:
        ths = list(runs["sampled_verify"].get("shift_time_s_by_threshold_Nm", {}))
        lines.append(f"    {'run':20} {'shift s':>8} " + " ".join(f"{'<' + t + ' Nm':>8}"
                                                                for t in ths)
                     + f" {'lost rad/s':>10} {'final z Nm':>10}")
        for n, f in runs.items():
            by = f.get("shift_time_s_by_threshold_Nm", {})
            lines.append(f"    {n:20} {f['shift_time_s']:8.3f} "
                         + " ".join(f"{_g(by.get(t), '8.3f'):>8}" for t in ths)
                         + f" {f['speed_lost_rad_s']:10.4f} {f['final_z_Nm']:10.2f}")
        lines.append(f"    (shift s: time after the command until |z| stays below "
                     f"{v['threshold_Nm']:g} Nm; then the same for other thresholds)")
    return lines


def schedule_lines(doc: dict, path: str) -> list[str]:
    """The per-gear table of a gain schedule."""
    kind = doc["kind"]
    key = "Kr" if kind == "speed" else "Kl"
    ts = f"{doc['Ts'] * 1e3:g} ms"
    lines = [f"Gain schedule ({kind}, {len(doc['gears'])} gears, Ts = {ts}); "
             f"{doc['parameters_from']}; {doc['operating_point']}",
             f"  {'gear':>4} {'i':>6} {'Kx1':>8} {'Kx2':>7} {'Kx3':>7} {key:>8} {'PM cont':>8} "
             f"{'PM Ts':>7} {'GM Ts':>7} {'DM Ts ms':>8} {'slowest':>8} {'zeta min':>8} "
             f"{'engine':>7}"]
    for r in doc["gears"]:
        g = r["gains"]
        mc, md = r["margins"]["continuous"], r["margins"]["sampled"]
        lines.append(
            f"  {r['gear']:4d} {r['i']:6.2f} {g['Kx'][0]:8.1f} {g['Kx'][1]:7.2f} "
            f"{g['Kx'][2]:7.1f} {g[key]:8.4g} {mc['phase_margin_deg']:8.1f} "
            f"{md['phase_margin_deg']:7.1f} {_g(md['gain_margin'], '7.3g'):>7} "
            f"{1e3 * md['delay_margin_s']:8.0f} {r['slowest_pole']:8.3f} "
            f"{r['min_damping']:8.3f} {r['engine_speed_rad_s']:6.0f}" + ("*" if r["warning"]
                                                                        else ""))
    lines.append("  (PM deg, GM factor, DM delay margin of the sampled loop; slowest closed-loop "
                 "pole 1/s; engine speed rad/s at the operating point, * outside the engine's "
                 "range)")
    out = [r["gear"] for r in doc["gears"] if r["warning"]]
    if out:
        lines.append(f"  warning: the operating point lies outside the engine's speed range "
                     f"in gear{'s' if len(out) > 1 else ''} {', '.join(map(str, out))} "
                     f"(warnings: in {path})")
    for p in doc.get("plots") or []:
        lines.append(f"  plot: {p}")
    lines.append(f"  wrote {path}")
    return lines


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
    lines = discrete_lines(doc)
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


def speed_summary(doc: dict, out: str) -> str:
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


def shift_summary(doc: dict, out: str) -> str:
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
