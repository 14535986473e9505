"""The paper's figure pair for a control session (tracking; error), plus the parameters.

- ``*-tracking.png``: reference, estimate and motion-capture curvature over time (degrees);
- ``*-error.png``: tracking error (mocap − reference) and estimation error (estimate − mocap);
- ``*-params.png``: Θ̂ = [m·L², K, D], the torque and the PWM duties (diagnostics).

matplotlib is imported here only, when figures are asked for.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

Array = np.ndarray


def plot_session(
    prefix: str | Path,
    t_s: Array,
    q_ref: Array,
    q_hat: Array,
    q_mocap: Array,
    q_true: Array | None,
    theta: Array,
    tau: Array,
    duty: Array,
    title: str = "",
) -> list[Path]:
    """Write the three PNGs next to ``prefix`` and return their paths (angles in rad in)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    prefix = Path(prefix)
    prefix.parent.mkdir(parents=True, exist_ok=True)
    deg = np.degrees
    paths = []

    def save(fig: Any, suffix: str) -> None:
        paths.append(prefix.with_name(f"{prefix.name}-{suffix}.png"))
        fig.savefig(paths[-1], dpi=110)
        plt.close(fig)

    def finish(fig: Any, ax: Any, ylabel: str, what: str) -> None:
        ax.set_xlabel("time [s]")
        ax.set_ylabel(ylabel)
        ax.legend(loc="upper right", fontsize=8)
        ax.set_title(f"{title} — {what}" if title else what)
        save(fig, what)

    fig, ax = plt.subplots(figsize=(10, 4), constrained_layout=True)
    ax.plot(t_s, deg(q_ref), "k--", lw=1.2, label="reference $q_d$")
    ax.plot(t_s, deg(q_mocap), lw=1.2, label="motion capture $q$")
    ax.plot(t_s, deg(q_hat), lw=0.9, alpha=0.85, label=r"estimate $\hat q$")
    if q_true is not None and np.isfinite(q_true).any():
        ax.plot(t_s, deg(q_true), lw=0.6, alpha=0.6, label="twin truth")
    finish(fig, ax, "degree of curvature [deg]", "tracking")

    fig, ax = plt.subplots(figsize=(10, 4), constrained_layout=True)
    ax.plot(t_s, deg(q_mocap - q_ref), lw=1.0, label="tracking error (mocap − reference)")
    ax.plot(
        t_s, deg(q_hat - q_mocap), lw=0.8, alpha=0.85, label="estimation error (estimate − mocap)"
    )
    ax.axhline(0.0, color="k", lw=0.5)
    finish(fig, ax, "error [deg]", "error")

    fig, axes = plt.subplots(3, 1, figsize=(10, 7), sharex=True, constrained_layout=True)
    for i, name in enumerate(
        ("$\\widehat{mL^2}$ [kg m²]", "$\\hat K$ [Nm/rad]", "$\\hat D$ [Nms/rad]")
    ):
        axes[0].plot(t_s, theta[:, i], lw=1.0, label=name)
    axes[0].set_yscale("log")
    axes[0].legend(loc="upper right", fontsize=8)
    axes[0].set_ylabel(r"$\hat\Theta$")
    axes[1].plot(t_s, tau, lw=0.8)
    axes[1].set_ylabel("torque [Nm]")
    axes[2].plot(t_s, duty[:, 0], lw=0.8, label="A")
    axes[2].plot(t_s, duty[:, 1], lw=0.8, label="B")
    axes[2].set_ylabel("PWM duty")
    axes[2].legend(loc="upper right", fontsize=8)
    axes[2].set_xlabel("time [s]")
    save(fig, "params")
    return paths
