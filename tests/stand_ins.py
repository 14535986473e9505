"""Stand-ins for running the controller on the digital twin before a model and a calibration
exist: a calibration computed from the twin's own pneumatics, and a "perfect" estimator that
reads the twin's truth.

For tests and benches on the twin only: not part of the library.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence

import numpy as np
from numpy.polynomial import Polynomial

from skinlearn.calibrate.pwm_map import Calibration, CompartmentMap, Estimate
from skinlearn.rig.base import Rig
from skinlearn.sim.config import TwinConfig
from skinlearn.sim.pneumatics import compartment_torque_nm, steady_pressure_kpa


def twin_calibration(cfg: TwinConfig | None = None, k_nominal: float = 1.0) -> Calibration:
    """The calibration that ``skinlearn calibrate-pwm`` would find on a noiseless twin.

    Per compartment: duties from the dead zone to saturation, the steady torque of each
    (``steady_pressure_kpa`` → ``compartment_torque_nm``), the steady curvature it holds
    against the true stiffness, θ = τ/K, and the torque in the calibration's nominal units,
    τ_nom = K_nom·θ (sources §1). A cubic duty(τ_nom) and its inverse are fitted with
    ``numpy.polynomial.Polynomial.fit``. Friction is ignored.
    """
    cfg = cfg or TwinConfig()
    p, seg = cfg.pneumatics, cfg.segment
    k_true = seg.stiffness_nm_per_rad
    comps = {}
    for i, name in enumerate(("A", "B")):
        duty = np.linspace(p.dead_zone_duty, p.saturation_duty, 60)
        torque = np.array(
            [compartment_torque_nm(steady_pressure_kpa(u, p), p.torque_max_nm[i], p) for u in duty]
        )
        tau_nom = k_nominal * torque / k_true
        fit = Polynomial.fit(tau_nom, duty, 3).convert()
        inverse = Polynomial.fit(duty, tau_nom, 3).convert()
        resid = inverse(duty) - tau_nom
        tau_max = float(tau_nom[-1])
        comps[name] = CompartmentMap(
            torque_to_duty=tuple(float(c) for c in fit.coef),
            duty_to_torque=tuple(float(c) for c in inverse.coef),
            torque_max_nm=tau_max,
            dead_zone_duty=p.dead_zone_duty,
            duty_at_max=p.saturation_duty,
            residual_rms_nm=float(np.sqrt(np.mean(resid**2))),
            residual_max_fraction=float(np.max(np.abs(resid)) / tau_max),
            levels=tuple(
                (float(u), float(t / k_nominal), float(t), True)
                for u, t in zip(duty[::6], tau_nom[::6], strict=True)
            ),
        )
    return Calibration(
        compartments=comps,
        stiffness_nm_per_rad=Estimate(k_true, 0.0),
        damping_nms_per_rad=Estimate(seg.damping_nms_per_rad * k_nominal / k_true, 0.0),
        k_nominal_nm_per_rad=k_nominal,
        max_duty=1.0,
        actuator_tau_s=0.5 * (p.tau_fill_s + p.tau_vent_s),
        info={"source": "twin pneumatics model (tests/stand_ins.py twin_calibration)"},
    )


class TruthEstimator:
    """A "perfect" estimator: the twin's true curvature, optionally delayed and noisy.

    ``lag_ticks`` delays it by whole ticks and ``noise_rad`` adds white Gaussian noise, to
    mimic an estimator (sources §2 measured drift with 30 ms lag and 1° noise). Takes no
    features. Needs a rig that knows its ground truth (the twin).
    """

    features: tuple[str, ...] = ()

    def __init__(self, rig: Rig, noise_rad: float = 0.0, lag_ticks: int = 0, seed: int = 0) -> None:
        self.rig = rig
        self.noise_rad = noise_rad
        self.lag_ticks = lag_ticks
        self._rng = np.random.default_rng(seed)
        self._history: deque[tuple[float, ...]] = deque(maxlen=lag_ticks + 1)
        self.nan_at_step: int | None = None  # test hook: return NaN at this step
        self.steps = 0

    def reset(self) -> None:
        self._history.clear()

    def step(self, x: Sequence[float]) -> float | tuple[float, ...]:
        """Segment 1's curvature as a float on a one-segment twin, else every segment's."""
        truth = self.rig.ground_truth()
        if truth is None:
            raise RuntimeError("TruthEstimator needs a rig with ground truth (the twin)")
        q = truth["curvatures_rad"]
        assert isinstance(q, list)
        self._history.append(tuple(q))
        self.steps += 1
        if self.nan_at_step is not None and self.steps >= self.nan_at_step:
            return math.nan if len(q) == 1 else (math.nan,) * len(q)
        value = self._history[0]
        if self.noise_rad > 0:
            value = tuple(v + self.noise_rad * float(self._rng.standard_normal()) for v in value)
        return value[0] if len(value) == 1 else value
