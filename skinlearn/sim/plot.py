"""Figures of a twin session: curvature, pressures and duty, skin signals over time."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure


def save_figure(fig: Figure, out: str | Path, **savefig: Any) -> Path:
    """Write ``fig`` to ``out`` (making its folder), close it and return the path."""
    out = Path(out)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(out, **savefig)
    finally:
        plt.close(fig)  # closed whether or not it could be written
    return out


@dataclass
class SessionTrace:
    """Arrays of one twin session. Times in seconds of twin time since the first tick.

    ``tick_*``: at the control rate (duty commanded, true curvature and pressures);
    ``skin_*``: every skin frame (host receive time, ADC counts per channel);
    ``mocap_*``: every mocap frame (host receive time, curvature from the base and tip
    poses in rad, NaN while either body is not tracked).
    """

    tick_t: np.ndarray
    tick_duty: np.ndarray
    tick_q: np.ndarray
    tick_pressure_kpa: np.ndarray
    skin_t: np.ndarray
    skin_adc: np.ndarray
    skin_channels: tuple[str, ...]
    mocap_t: np.ndarray
    mocap_q: np.ndarray
    warmup_end_s: float


def plot_session(trace: SessionTrace, out: str | Path, title: str = "") -> Path:
    """Write a three-panel PNG of ``trace`` to ``out`` and return its path."""
    fig, axes = plt.subplots(3, 1, figsize=(11, 8), sharex=True, constrained_layout=True)
    ax = axes[0]
    ax.plot(trace.tick_t, np.degrees(trace.tick_q), lw=1.2, label="true (twin)")
    ax.plot(trace.mocap_t, np.degrees(trace.mocap_q), lw=0.6, alpha=0.8, label="motion capture")
    ax.set_ylabel("curvature [deg]")
    ax.legend(loc="upper right", fontsize=8)
    ax = axes[1]
    ax2 = ax.twinx()
    for i, name in enumerate(("A", "B")):
        ax.plot(trace.tick_t, trace.tick_pressure_kpa[:, i], lw=1.0, label=f"pressure {name}")
        duty = trace.tick_duty[:, i]
        ax2.step(trace.tick_t, duty, where="post", lw=0.5, alpha=0.5, ls="--", label=f"duty {name}")
    ax.set_ylabel("pressure [kPa]")
    ax2.set_ylabel("PWM duty")
    ax2.set_ylim(-0.05, 1.05)
    ax.legend(loc="upper left", fontsize=8)
    ax2.legend(loc="upper right", fontsize=8)
    ax = axes[2]
    for i, name in enumerate(trace.skin_channels):
        ax.plot(trace.skin_t, trace.skin_adc[:, i], lw=0.5, label=f"skin {name}")
    ax.set_ylabel("raw strain [ADC counts]")
    ax.set_xlabel("time [s]")
    ax.legend(loc="upper right", fontsize=8)
    if trace.warmup_end_s > 0:
        for a in axes:
            a.axvspan(0, trace.warmup_end_s, color="0.9", zorder=-1)
        axes[0].text(
            0.5, 0.95, "warm-up", transform=axes[0].get_xaxis_transform(), fontsize=8, va="top"
        )
    if title:
        fig.suptitle(title)
    return save_figure(fig, out, dpi=110)


def plot_rod_shapes(snapshots: list[tuple[float, np.ndarray]], out: str | Path) -> Path:
    """The rod's centre line at a few instants (solid) beside the constant-curvature arc of the
    same tip angle and length (dashed), in the base frame (mm); the legend gives each one's
    largest distance between points of the same arc length.

    ``snapshots``: (time s, points (n, 2) m from base to tip). The arc of bend q over length L
    is :math:`p(s) = \\frac{L}{q}(\\sin(qs/L),\\ 1 - \\cos(qs/L))`."""
    fig, ax = plt.subplots(figsize=(6.5, 5.5))
    colors = plt.get_cmap("viridis")(np.linspace(0, 0.9, len(snapshots)))

    def arc(q: float, s: np.ndarray, length: float) -> np.ndarray:
        if abs(q) < 1e-9:
            return np.column_stack([s, np.zeros_like(s)])
        return np.column_stack([np.sin(q * s / length), 1 - np.cos(q * s / length)]) * (length / q)

    for (t, pts), color in zip(snapshots, colors, strict=True):
        seg = np.diff(pts, axis=0)
        s_pts = np.concatenate([[0.0], np.cumsum(np.hypot(seg[:, 0], seg[:, 1]))])
        length = float(s_pts[-1])
        q = float(np.arctan2(seg[-1, 1], seg[-1, 0]))  # the tip's tangent: its angle to the base
        gaps = np.hypot(*(pts - arc(q, s_pts, length)).T)
        k = int(np.argmax(gaps))
        curve = arc(q, np.linspace(0.0, length, 100), length)
        ax.plot(1e3 * pts[:, 0], 1e3 * pts[:, 1], "-", color=color, lw=2,
                label=f"t = {t:.2f} s, q = {np.degrees(q):.1f}°, "
                f"largest gap {1e3 * gaps[k]:.1f} mm")  # fmt: skip
        ax.plot(1e3 * curve[:, 0], 1e3 * curve[:, 1], "--", color=color, lw=1)
    ax.set_aspect("equal")
    ax.set_xlabel("x along the base tangent [mm]")
    ax.set_ylabel("y toward compartment A [mm]")
    ax.set_title("rod (solid) vs PCC arc of the same tip angle (dashed)")
    ax.legend(fontsize=8, loc="lower left")
    ax.grid(alpha=0.3)
    return save_figure(fig, out, dpi=120, bbox_inches="tight")
