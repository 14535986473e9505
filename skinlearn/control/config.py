"""The controller's configuration (``controller.toml`` in a bundle), every default justified.

A file names only what it changes; ``ControllerConfig.paper()`` is the paper's law exactly
(no projection, no σ-modification, no dead zone, no freeze on saturation). See
``docs/control.md`` for the equations and for the twin runs behind the robust defaults.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from skinlearn.config import ConfigError, bounded, check_ranges, dumps_toml, load_toml
from skinlearn.sim.chain import Chain, gravity_in_base

Triple = tuple[float, float, float]

# The paper's nominal model in the calibration's torque units (τ = K_nom·θ_ss, K_nom = 1
# Nm/rad): m1·L1² = 0.110 kg × (0.124 m)² (sources §1, before the skins), K = K_nom, D = 0.2.
NOMINAL_THETA: Triple = (0.110 * 0.124**2, 1.0, 0.2)


@dataclass(frozen=True)
class ControllerConfig:
    """Gains, robustification, the q̇ filter, safety limits and the tick rate.

    Slotine–Li law (sources §1, the paper's values):
        lambda_per_s: 3.2 — λ, the error's decay rate on s = 0 (1/s).
        gamma: (1.2, 1.2, 1.2) — the diagonal of Γ (the paper's scalar Γ = 1.2).
        kd: 0.8 — K_D (Nms/rad).
        theta0: (0.6, 0.1, 0.1) — Θ̂(0) = [m·L², K, D], deliberately far from the nominal
            values (the paper's choice; m·L² is ~300× too large, K and D too small).

    Robustification (sources §2; Ioannou & Sun 1996):
        projection: true — keep Θ̂ in [theta_min, theta_max] after every update.
        theta_min: (1e-4, 0.05, 0.01) — every parameter stays positive: m·L² ≥ 1e-4 kg·m²
            (a 20 g, 7 cm segment), K ≥ 0.05 Nm/rad, D ≥ 0.01 Nms/rad (a twentieth of the
            nominal values).
        theta_max: (1.0, 5.0, 1.0) — m·L² ≤ 1 (the bound contains the paper's Θ̂(0) = 0.6, so
            the paper's start is not projected away; physically m·L² ~ 0.002), K ≤ 5× and
            D ≤ 5× nominal. These cap the noise-driven drift sources §2 measured (D to 2.6 in
            60 s), where the loop blew up.
        sigma: 0.05 — σ-modification: leakage of Θ̂ towards sigma_anchor with time constant
            1/(Γσ) ≈ 17 s. On the twin (1–2° noise, 30–50 ms lag, 120–300 s) it bounds the
            drift that blows the paper's law up (D̂ → 12.6), and still lets K̂ follow a
            calibration that is 30–40 % off (σ = 0.2 pins Θ̂ to the anchor and tracks worse
            there; docs/control.md has the runs).
        sigma_anchor: the nominal model (m1·L1² = 0.0017 kg·m², K = 1, D = 0.2) — what Θ̂
            relaxes to when the error carries no information; not Θ̂(0), which would pull K
            towards 0.1.
        dead_zone_rad_s: 0.0 — the dead zone δ on s (rad/s); off by default: σ-modification and
            projection already bound Θ̂, and a dead zone sized to the estimator's noise also
            freezes the adaptation to the tracking errors of a few degrees that it should
            remove. Size it to ~2× the rms of s at rest if used.
        freeze_when_saturated: true — hold Θ̂ while the torque command lies outside the
            calibrated range: the error then says nothing about the parameters (anti-windup).

    q̇ from the estimate (docs/control.md, "Choosing the q̇ filter"):
        qdot_cutoff_hz: 0.5 — cutoff of the filtered derivative. With the paper's K_D = 0.8
            against D ≈ 0.2 and a ~0.1 s pneumatic lag, the K_D·q̇ path crosses over near
            40 rad/s, where a few tens of ms of estimator lag remove all phase margin; a
            second-order roll-off at 0.5 Hz moves the crossover to ~9 rad/s and keeps ≈ 40° of
            margin with 30 ms of lag (on the twin: stable up to ≥ 50 ms and 2° noise, where
            4 Hz limit-cycles at 30 ms).
        qdot_filter_order: 2 — a second-order Butterworth: the derivative gain falls off above
            the cutoff instead of staying flat (first order).
        qdot_of: "error" — differentiate the tracking error q̂ − q_d and add the exact q̇_d
            (the reference is known analytically), so the filter's delay (√2/ω_c ≈ 0.45 s)
            acts only on the small error, not on the whole motion; the feedback loop is the
            same. "estimate" differentiates q̂ itself. On the twin "error" halves the RMSE of
            the fast presets (1.7–1.8° → 0.7–0.8°).

    Safety:
        max_duty: 1.0 — PWM clamp on top of the rig's and the calibration's own.
        curvature_limit_rad: 1.2217 (70°) — beyond what the presets ask (≤ 42.5°) and near the
            most the segment bends at full supply (~60°); an estimate or a valid motion-capture
            curvature beyond it is a fault, and a reference beyond it is refused.
        sigma_limit_rad: 0.0873 (5°) — vent when the estimator's σ̂ (a seed ensemble's
            calibrated spread, :mod:`skinlearn.control.safety`) exceeds it; estimators
            without σ̂ are not checked. σ̂ is calibrated so that 95 % of the α errors lie
            within ±2σ̂; 5° is several times the σ̂ the twin's and the real recordings'
            ensembles give in normal use (docs/training.md) and 2σ̂ = 10° is a third of the
            presets' ±30° amplitude, beyond which the estimate is no basis for tracking.
        watchdog_ticks: 2 — vent no later than this many ticks after the first missing skin
            frame was due: the timeout is (watchdog_ticks − 1) tick periods plus one frame
            period of the skin board (15.8 ms at 85 Hz and 250 Hz), so one late frame does not
            trip it.

    Timing:
        prewarm_lead_s: 0.0005 — this long before each tick, take the frames that have
            arrived by then (they are the tick's; the deadline takes the rest) and run the
            tick's computations once on the previous inputs, throwing the results away (the
            law is pure, the estimator's state is not advanced), so that the tick itself has
            less to take in and runs with warmer caches. Measured here: the first ONNX step
            after an 11 ms sleep takes ~0.1–0.45 ms, ~0.07 ms after the pre-warm. 0 turns it
            off.
        spin_s: 0.0 — busy-wait this long before each deadline instead of sleeping (from
            before the pre-warm if it is longer than ``prewarm_lead_s``); the loop yields to
            the process's other threads on every turn. On a PC with a core to spare for the
            controller it keeps the CPU awake and the caches warm: against the emulator,
            tick compute p99 0.46 ms with 1 ms, 0.58–0.64 ms without. Off by default: on this
            2-vCPU virtual machine the spinning starved the emulated boards in the other
            process (their stream went silent for 32–62 ms, docs/control.md).

    The model's geometry (``docs/control.md``, "n segments"; the number of segments is
    ``len(lengths_m)``):
        lengths_m: (0.124,) — each segment's inextensible length (m), base to tip; the
            paper's L1 = 124 mm. Measured, not adapted: Θ̂ holds m_i·L_i², K_i, D_i.
        mounting: "table" — "table" (bending plane horizontal, no gravity in the model),
            "hanging" (base tangent straight down) or "tilt" (plane vertical, base tangent
            ``tilt_rad`` from straight down; π stands upright).
        tilt_rad: 0.0 — see ``mounting``.
        The gains, bounds and anchors above are per segment: the same (m·L², K, D) triple for
        every segment.

    Session:
        rate_hz: None — the tick rate; None takes the bundle's (the estimator's) rate, which
            it must equal (the LSTM's dynamics are rate-specific: 85 Hz uni, 60 Hz bi).
        warmup: true — two inflate/deflate cycles of each compartment before the trajectory,
            5 s each (sources §1: done before every experiment); the estimator runs through them.
        warmup_interval_s: 5.0.
    """

    lambda_per_s: float = bounded(3.2, 0.0, 1e3, "1/s", open_lo=True)
    gamma: Triple = (1.2, 1.2, 1.2)
    kd: float = bounded(0.8, 0.0, 1e3, "Nms/rad")
    theta0: Triple = (0.6, 0.1, 0.1)
    projection: bool = True
    theta_min: Triple = (1e-4, 0.05, 0.01)
    theta_max: Triple = (1.0, 5.0, 1.0)
    sigma: float = bounded(0.05, 0.0, 1e3, "1")
    sigma_anchor: Triple = NOMINAL_THETA
    dead_zone_rad_s: float = bounded(0.0, 0.0, 1e3, "rad/s")
    freeze_when_saturated: bool = True
    qdot_cutoff_hz: float = bounded(0.5, 0.0, 1e3, "Hz", open_lo=True)
    qdot_filter_order: int = bounded(2, 1, 2)
    qdot_of: Literal["error", "estimate"] = "error"
    max_duty: float = bounded(1.0, 0.0, 1.0, open_lo=True)
    curvature_limit_rad: float = bounded(
        math.radians(70.0), 0.0, math.pi, "rad", open_lo=True, open_hi=True
    )
    sigma_limit_rad: float = bounded(math.radians(5.0), 0.0, math.pi, "rad", open_lo=True)
    watchdog_ticks: int = bounded(2, 1, 1000, "ticks")
    prewarm_lead_s: float = bounded(0.0005, 0.0, 1.0, "s")
    spin_s: float = bounded(0.0, 0.0, 1.0, "s")
    lengths_m: tuple[float, ...] = (0.124,)
    mounting: Literal["table", "hanging", "tilt"] = "table"
    tilt_rad: float = 0.0
    rate_hz: float | None = bounded(None, 1.0, 1000.0, "Hz")
    warmup: bool = True
    warmup_interval_s: float = bounded(5.0, 0.0, 600.0, "s", open_lo=True)

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.type == "Triple" and (not isinstance(value, tuple) or len(value) != 3):
                raise ValueError(f"{f.name} must hold 3 numbers (for m·L², K and D), got {value!r}")
            for v in value if isinstance(value, tuple) else (value,):
                if isinstance(v, float) and not math.isfinite(v):
                    raise ValueError(f"{f.name} must be finite, got {value}")
        check_ranges(self)
        if any(g < 0 for g in self.gamma):
            raise ValueError("gamma must be >= 0")
        if any(lo > hi for lo, hi in zip(self.theta_min, self.theta_max, strict=True)):
            raise ValueError("theta_min must not exceed theta_max")
        if self.projection and any(lo <= 0 for lo in self.theta_min):
            raise ValueError("theta_min must be > 0: every parameter is physically positive")
        if self.projection and not all(
            lo <= t <= hi
            for lo, t, hi in zip(self.theta_min, self.theta0, self.theta_max, strict=True)
        ):
            raise ValueError(
                f"theta0 {self.theta0} lies outside the projection bounds "
                f"[{self.theta_min}, {self.theta_max}]"
            )
        if self.qdot_of not in ("error", "estimate"):
            raise ValueError("qdot_of must be 'error' or 'estimate'")
        if not 1 <= len(self.lengths_m) <= 8 or any(not 0 < x <= 10 for x in self.lengths_m):
            raise ValueError("lengths_m must hold 1 to 8 lengths within (0, 10] m")
        gravity_in_base(self.mounting, self.tilt_rad)  # names a bad mounting

    @property
    def n_segments(self) -> int:
        return len(self.lengths_m)

    def with_geometry(
        self, lengths_m: tuple[float, ...], mounting: str, tilt_rad: float = 0.0
    ) -> ControllerConfig:
        """This configuration for a robot of these segments and this mounting.

        With gravity in the model (not on a table) the mass term drives the gravity
        feedforward, and two things of the paper's table settings no longer fit:

        - Θ̂(0)'s m·L² = 0.6 (~350× the nominal) asks tens of Nm of every segment, saturates
          every compartment and — with ``freeze_when_saturated`` — freezes the adaptation for
          good (twin, n = 2 hanging, uni-high: 35° and 42° RMSE, 100 % saturated). Here m·L²
          starts at the nominal and is bounded at 10× it.
        - The gravity column of Y is ~(g/L)/12 ≈ 7 per rad against 1 for K, while m·L² is
          ~600× smaller than K: with the same Γ the mass estimate moves thousands of times
          faster than K̂ relative to its size and swings between its bounds (twin, 40 s:
          segment 1 at 3.6° RMSE, 13 % saturated). Its gain is scaled by the nominal m·L²/K
          (Γ_m = 1.2 × 0.0017 ≈ 0.002): 0.84° and 1.70°, never saturated.

        On a table nothing changes (the mass barely matters there)."""
        out = dataclasses.replace(
            self,
            lengths_m=tuple(lengths_m),
            mounting=mounting,  # type: ignore[arg-type]
            tilt_rad=tilt_rad,
        )
        if mounting == "table":
            return out
        m_nom, k_nom = NOMINAL_THETA[0], NOMINAL_THETA[1]
        return dataclasses.replace(
            out,
            theta0=(min(out.theta0[0], m_nom), *out.theta0[1:]),
            theta_max=(min(out.theta_max[0], 10 * m_nom), *out.theta_max[1:]),
            gamma=(out.gamma[0] * m_nom / k_nom, *out.gamma[1:]),
        )

    def chain(self) -> Chain:
        """The model's geometry: the segments' lengths and the in-plane gravity."""
        return Chain(tuple(self.lengths_m), gravity_in_base(self.mounting, self.tilt_rad))

    @classmethod
    def paper(cls, **changes: object) -> ControllerConfig:
        """The paper's law exactly: its gains and Θ̂(0), no projection, σ-modification, dead
        zone or saturation freeze (sources §1). The paper does not say how it obtained q̇; the
        q̇ filter keeps its defaults."""
        base = cls(
            projection=False,
            sigma=0.0,
            dead_zone_rad_s=0.0,
            freeze_when_saturated=False,
        )
        return dataclasses.replace(base, **changes)  # type: ignore[arg-type]

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(dumps_toml(self))
        return path

    @classmethod
    def load(cls, path: str | Path) -> ControllerConfig:
        return load_toml(cls, path)


__all__ = ["NOMINAL_THETA", "ConfigError", "ControllerConfig"]
