"""The calibration's figure (the paper's "PWM vs torque" plot, residuals, the step fits) and
table."""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from numpy.polynomial import Polynomial
from rich.table import Table

from skinlearn.calibrate.fit import FitReport, map_torque
from skinlearn.calibrate.pwm_map import CompartmentMap
from skinlearn.sim.plot import save_figure


def plot(report: FitReport, out: str | Path) -> Path:
    cal = report.calibration
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5), constrained_layout=True)
    ax, ax_r = axes
    for name, color in (("A", "tab:blue"), ("B", "tab:orange")):
        if name not in report.levels:
            continue
        m = cal.compartments[name]
        lv = np.array(
            [(u, t, used) for (u, _, t, _), used in zip(m.levels, report.used[name], strict=True)]
        )
        sign = 1.0 if name == "A" else -1.0
        used = lv[:, 2].astype(bool)
        ax.plot(sign * lv[used, 1], lv[used, 0], "o", color=color, label=f"{name}: measured")
        ax.plot(sign * lv[~used, 1], lv[~used, 0], "x", color=color, label=f"{name}: left out")
        p = Polynomial(m.torque_to_duty)
        grid = np.linspace(0, m.torque_max_nm, 200)
        ax.plot(sign * grid, p(grid), "-", color=color, label=f"{name}: cubic fit")
        t_meas = lv[used, 1]
        t_hat = map_torque(p, m.torque_max_nm, lv[used, 0])
        resid = 100 * (t_hat - t_meas) / m.torque_max_nm
        ax_r.plot(sign * t_meas, resid, "o-", color=color, label=name)
    ax.set_xlabel("torque τ = K_nom·θ_ss [Nm]  (+: compartment A, −: B)")
    ax.set_ylabel("PWM duty")
    ax.set_title("PWM vs torque")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    ax_r.axhline(0, color="0.5", lw=0.8)
    ax_r.set_xlabel("torque [Nm]")
    ax_r.set_ylabel("map residual [% of range]")
    ax_r.set_title("residuals of the cubic")
    ax_r.legend(fontsize=8)
    ax_r.grid(alpha=0.3)
    return save_figure(fig, out, dpi=110)


def table(report: FitReport) -> Table:
    cal = report.calibration
    t = Table(title="calibration")
    t.add_column("quantity")
    for name in ("A", "B"):
        t.add_column(f"compartment {name}", justify="right")
    comp = {n: cal.compartments[n] for n in ("A", "B")}

    def row(label: str, fmt: Callable[[str, CompartmentMap], str]) -> None:
        t.add_row(label, *(fmt(n, comp[n]) if n in report.levels else "—" for n in ("A", "B")))

    row("levels used / measured", lambda n, m: f"{sum(report.used[n])} / {len(m.levels)}")
    row("dead zone (duty)", lambda n, m: f"{m.dead_zone_duty:.3f}")
    row("torque range [Nm]", lambda n, m: f"0 … {m.torque_max_nm:.3f}")
    row("duty at range end", lambda n, m: f"{m.duty_at_max:.3f}")
    row("cubic residual max", lambda n, m: f"{100 * m.residual_max_fraction:.2f} % of range")
    row(
        "round trip τ→PWM→τ max",
        lambda n, m: f"{100 * report.round_trip_max_fraction[n]:.2f} % of range",
    )

    def step_row(label: str, fmt: Callable[[dict[str, float]], str]) -> None:
        row(label, lambda n, m: fmt(report.step_fits[n]) if n in report.step_fits else "—")

    step_row("step fit K [Nm/rad]", lambda s: _with_std(s, "K"))
    step_row("step fit D [Nms/rad]", lambda s: _with_std(s, "D"))
    step_row(
        "actuator fill / vent τ [s]", lambda s: f"{s['tau_fill_s']:.3f} / {s['tau_vent_s']:.3f}"
    )
    if any("K_true_torque" in s for s in report.step_fits.values()):
        step_row(
            "K, D against true torque",
            lambda s: f"{s['K_true_torque']:.3f}, {s['D_true_torque']:.4f}",
        )
    k, d = cal.stiffness_nm_per_rad, cal.damping_nms_per_rad
    t.add_row("K (both) [Nm/rad]", f"{k.value:.4f} ± {k.std:.4f}", "")
    t.add_row("D (both) [Nms/rad]", f"{d.value:.4f} ± {d.std:.4f}", "")
    return t


def _with_std(s: dict[str, float], key: str) -> str:
    std = s[f"{key}_std"]
    return f"{s[key]:.4f} ± {std:.4f}" if math.isfinite(std) else f"{s[key]:.4f}"
