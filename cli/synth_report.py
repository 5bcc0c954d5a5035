"""Printed summaries of the sampled controller, its verification and the gain schedule."""

from __future__ import annotations

import math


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
