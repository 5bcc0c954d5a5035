"""Designs for every gear: the gain schedule of a speed or gear-shift controller.

Per gear the lumped Model 1 parameters come from :func:`.closedloop.params_for_gear`
(the params' own gear from the file, the others from the physical set: the file's
``physical`` section over the vehicle config's, or the vehicle config's alone when
the file has none), the continuous design is made with the same weights, sampled
at ``Ts`` (:mod:`.discrete`), and its loop margins are taken continuous and
sampled (:mod:`.sampled_loop`). Every gear is designed at the engine speed of the
params' gear's operating point (wheel speed times its ratio): a truck shifts to keep
the engine in its range, so the same wheel speed in every gear would put the top
gears below idle. That engine speed is checked against the engine's range
(``engine.speed_range``) as for one gear.
"""

from __future__ import annotations

import re
from dataclasses import replace

import numpy as np

from . import discrete as dc
from . import lqg
from . import sampled_loop as sl
from .closedloop import design_model, params_for_gear, round_sig, transmission_split

SCHEMA = "drvid.controller_schedule/1"


def parse_gears(text: str, gears: range) -> list[int]:
    """Gears from ``1-14``, ``1,7,14`` or ``1-3,9``; each must be a gear of ``gears``."""
    out: list[int] = []
    for part in str(text).split(","):
        m = re.fullmatch(r"\s*(\d+)\s*(?:-\s*(\d+)\s*)?", part)
        if not m:
            raise ValueError(f"gears {text!r}: expected e.g. 1-14 or 1,7,14")
        a, b = int(m.group(1)), int(m.group(2) or m.group(1))
        if b < a:
            raise ValueError(f"gears {text!r}: range {a}-{b} runs backwards")
        for g in range(a, b + 1):
            if g not in gears:
                raise ValueError(f"gears {text!r}: gear {g} is not one of the vehicle's "
                                 f"{gears.start}-{gears.stop - 1}")
            if g not in out:
                out.append(g)
    return out


def _design(kind: str, dm, vehicle, kw: dict, split_method: str):
    from . import gearshift as gs
    from . import speed as sp

    if kind == "speed":
        return sp.design_speed(dm, **kw)
    split = transmission_split("model1", dm.values, dm.i_t, split_method, vehicle)
    return gs.design_gearshift(dm, split, **kw)


def _row(kind: str, gear: int, design, ctrl, loop_ctrl, vehicle) -> dict:
    dm = design.dm
    mc = design.margins
    md = sl.loop_margins(sl.discrete_loop(loop_ctrl, dm.A, dm.B, design.loop_observer.C))
    poles = design.closed_loop_poles
    zeta = -poles.real / np.maximum(np.abs(poles), 1e-300)
    engine = design.wheel_speed * dm.i
    warn = vehicle.engine_speed_warning(
        engine, f"gear {gear} at wheel speed {design.wheel_speed:g} rad/s")
    return {
        "gear": gear, "i_t": dm.i_t, "i_f": dm.i_f, "i": dm.i,
        "design_parameters": round_sig(dict(dm.values)),
        "engine_speed_rad_s": engine,
        "gains": round_sig(design.gains.as_dict()),
        "margins": {"continuous": round_sig(mc.as_dict()),
                    "sampled": round_sig(md.as_dict())},
        "closed_loop_poles": lqg.complex_list(poles),
        "slowest_pole": float(np.max(poles.real)),
        "min_damping": float(np.min(zeta)),
        "discrete": dc.controller_dict(ctrl),
        "warning": warn,
    }


def gain_schedule(kind: str, pf, vehicle, gears: list[int], *, design_kw: dict,
                  Ts: float = dc.DEFAULT_TS, resolution: float = dc.DEFAULT_RESOLUTION,
                  split_method: str = "assumption") -> tuple[dict, str | None]:
    """Designs of ``kind`` (``speed``/``gearshift``) for ``gears``.

    Parameters
    ----------
    pf, vehicle
        Params file and vehicle config.
    gears
        Gears to design for.
    design_kw
        Keyword arguments of :func:`.speed.design_speed` / :func:`.gearshift.design_gearshift`
        (eta, alpha, sensor, rho, wheel_speed, load, ...).
    Ts, resolution
        Sampling time [s] and torque resolution [Nm] of the sampled controllers.

    Returns
    -------
    doc, note
        The ``drvid.controller_schedule/1`` document and a note on where the other
        gears' parameters came from (None if from the file's own physical set).
    """
    from driveline_id.models import parse_model_name

    note = None
    if not pf.physical:
        pf = replace(pf, physical=dict(vehicle.physical))
        note = (f"gears other than {pf.gear} from the vehicle config's physical set "
                f"({vehicle.name}); the params file has none")
    veh = replace(vehicle, physical={**vehicle.physical, **pf.physical})
    base = parse_model_name(pf.model_name).base
    limits = (veh.limits["u_min"], veh.limits["u_max"])
    rows = []
    i_ref = float(pf.ratios["i_t"]) * float(pf.ratios["i_f"])
    engine_speed = float(design_kw["wheel_speed"]) * i_ref
    for g in gears:
        gear, values, i_t, i_f = params_for_gear(pf, g, veh)
        kw = dict(design_kw)
        kw["wheel_speed"] = engine_speed / (i_t * i_f)
        if kw.get("load") is None:
            kw["load"] = float(values.get("l", 3000.0))
        design = _design(kind, design_model(values, i_t, i_f, veh, base), veh, kw,
                         split_method)
        ctrl = dc.discretise(design, Ts, limits, resolution)
        loop_ctrl = dc.discretise(design, Ts, limits, resolution,
                                  observer=design.loop_observer)
        rows.append(_row(kind, gear, design, ctrl, loop_ctrl, veh))
    doc = {"schema": SCHEMA, "kind": kind, "params_file": str(pf.path), "model": pf.model_name,
           "vehicle": veh.name, "params_gear": pf.gear, "Ts": Ts,
           "torque_resolution_Nm": resolution,
           "design": {k: v for k, v in design_kw.items() if v is not None},
           "operating_point": f"engine speed {engine_speed:.4g} rad/s in every gear (the "
                              f"params' gear {pf.gear} at wheel speed "
                              f"{float(design_kw['wheel_speed']):g} rad/s)",
           "engine_speed_range": (list(veh.engine_speed_range) if veh.engine_speed_range
                                  else None),
           "parameters_from": note or "the params file (its gear) and its physical section",
           "warnings": [r["warning"] for r in rows if r["warning"]],
           "gears": rows}
    return doc, note


def plot_schedule(path, doc: dict) -> str:
    """Gains, margins and closed-loop poles against the gear (one PNG)."""
    from .plots import _pyplot

    plt = _pyplot()
    rows = doc["gears"]
    g = [r["gear"] for r in rows]
    fig, axes = plt.subplots(2, 2, figsize=(10, 7.5))
    a = axes[0, 0]
    for k, lab in enumerate(("Kx1 [Nm/rad]", "Kx2 [Nm s/rad]", "Kx3 [Nm s/rad]")):
        a.semilogy(g, [abs(r["gains"]["Kx"][k]) for r in rows], "o-", label=f"|{lab}|")
    key = "Kr" if doc["kind"] == "speed" else "Kl"
    a.semilogy(g, [abs(r["gains"][key]) for r in rows], "s--", label=f"|{key}|")
    a.set_title("continuous gains")
    a.legend(fontsize=7)
    a = axes[0, 1]
    a.plot(g, [r["margins"]["continuous"]["phase_margin_deg"] for r in rows], "o-",
           label="phase margin, continuous")
    a.plot(g, [r["margins"]["sampled"]["phase_margin_deg"] for r in rows], "s--",
           label=f"phase margin, sampled Ts = {doc['Ts'] * 1e3:g} ms")
    a.set_ylabel("deg")
    a2 = a.twinx()
    a2.semilogy(g, [r["margins"]["sampled"]["gain_margin"] for r in rows], "^:", color="C3",
                label="gain margin, sampled")
    a2.set_ylabel("gain margin [-]")
    a.set_title("margins of F_y G")
    a.legend(fontsize=7, loc="lower left")
    a2.legend(fontsize=7, loc="lower right")
    a = axes[1, 0]
    cmap = plt.get_cmap("viridis")
    for k, r in enumerate(rows):
        p = np.array([complex(*v) if isinstance(v, list) else complex(v)
                      for v in r["closed_loop_poles"]])
        p = p[np.abs(p) < 30]
        a.plot(p.real, p.imag, "x", color=cmap(k / max(1, len(rows) - 1)),
               label=f"gear {r['gear']}" if k in (0, len(rows) - 1) else None)
    a.axvline(0, color="0.6", lw=0.8)
    a.set_xlabel("Re [1/s]")
    a.set_ylabel("Im [1/s]")
    a.set_title("closed-loop poles (|p| < 30 1/s)")
    a.legend(fontsize=7)
    a = axes[1, 1]
    a.plot(g, [r["engine_speed_rad_s"] for r in rows], "o-", label="engine speed at the point")
    for k, v in enumerate(doc.get("engine_speed_range") or ()):
        a.axhline(v, color="C3", ls="--", lw=0.8, label="engine.speed_range" if k == 0 else None)
    a.legend(fontsize=7)
    a.set_xlabel("gear")
    a.set_ylabel("rad/s")
    a.set_title("operating point")
    for a in axes.ravel():
        a.grid(True, alpha=0.3)
    for a in axes[0]:
        a.set_xlabel("gear")
    fig.suptitle(f"{doc['kind']} controller gain schedule, {doc['vehicle']}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path)


def schedule_with_plot(kind: str, pf, vehicle, gears: list[int], *, design_kw: dict,
                       Ts: float, resolution: float, split_method: str = "assumption",
                       plot_dir=None) -> dict:
    """The gain schedule over ``gears`` (:func:`gain_schedule`) and, with ``plot_dir``, its
    plot ``KIND_schedule.png`` there (named in the document's ``plots``)."""
    from pathlib import Path

    doc, _ = gain_schedule(kind, pf, vehicle, gears, design_kw=design_kw, Ts=Ts,
                           resolution=resolution, split_method=split_method)
    if plot_dir is not None:
        Path(plot_dir).mkdir(parents=True, exist_ok=True)
        doc["plots"] = [plot_schedule(Path(plot_dir) / f"{kind}_schedule.png", doc)]
    return doc
