r"""Fit the calibration from a recorded step experiment.

Per compartment (sources §1, the paper's procedure):

1. the steady curvature :math:`\theta_{ss,i}` of each PWM level (the mean mocap curvature over
   the level's last steady window) gives the torque :math:`\tau_i = K_{nom}|\theta_{ss,i}|`;
2. levels bending less than ``dead_zone_rad`` are in the valves' dead zone; the dead-zone
   edge :math:`u_0` is where the first active levels extrapolate to zero torque;
3. levels past the saturation knee (a step between levels adding less than
   ``saturation_gain_fraction`` of the largest step) are dropped;
4. a cubic :math:`u = p(\tau)` through :math:`(0, u_0)` and the active levels, and the inverse
   cubic :math:`\tau = g(u)`, both least squares (numpy.polynomial);
5. checks: at least 4 active levels, :math:`p` monotonic on the range, residuals.

Then K and D from each compartment's torque step. With :math:`M/D \approx 0.25` ms the
segment is first order, :math:`D\dot\theta + K\theta = \tau(t)`, but the torque itself rises
with the chambers' fill lag and falls with their (different) vent lag. The model fitted to the
rise and the fall together (scipy.optimize.least_squares) is

.. math::

    \tau(t) = \tau_{cmd}\,a(t), \quad \dot a = (1 - a)/\tau_{fill} \text{ (on)}, \quad
    \dot a = -a/\tau_{vent} \text{ (off)}, \qquad
    \dot\theta = (\tau(t) - K\theta)/D

(the command goes out on the tick that starts the step; transport delays of a few ms are
absorbed by the actuator lags). Rise and fall share K and D but not the actuator lags, which is what
separates :math:`D/K` from the actuator. Torque is in the calibration's nominal units
(:math:`K_{nom}\theta_{ss}`), so K is identified relative to :math:`K_{nom}` — it comes out
≈ :math:`K_{nom}` by construction, and D is the physical damping in the same units. Where the
rig reports the true torque (the twin), the fit is repeated against it for comparison.
"""

from __future__ import annotations

import json
import math
import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.polynomial import Polynomial
from scipy.optimize import least_squares

from skinlearn.calibrate import CalibrationError, gravity
from skinlearn.calibrate.experiment import CalibrationConfig
from skinlearn.calibrate.pwm_map import Calibration, CompartmentMap, Estimate, GravityFit
from skinlearn.record.inspect import SessionFile


class CalibrationWarning(UserWarning):
    """Something in the calibration deserves a look (a level that never settled, saturation)."""


@dataclass(frozen=True)
class Level:
    duty: float
    theta_rad: float
    settled: bool


@dataclass
class FitReport:
    """Everything the table and the figure show, beside the calibration itself."""

    calibration: Calibration
    levels: dict[str, list[Level]]
    used: dict[str, list[bool]]
    round_trip_max_fraction: dict[str, float]
    step_fits: dict[str, dict[str, float]]
    warnings: list[str] = field(default_factory=list)


def fit_compartment(
    levels: list[Level],
    cfg: CalibrationConfig,
    name: str,
    warn: list[str],
    torques: list[float] | None = None,
) -> tuple[CompartmentMap, list[bool], float]:
    """Fit one compartment's torque → duty cubic and its inverse from its levels; each
    level's torque magnitude is ``torques`` (gravity taken out, :mod:`.gravity`) where
    given, else :math:`K_{nom}|\theta|`."""
    order = sorted(range(len(levels)), key=lambda i: levels[i].duty)
    levels = [levels[i] for i in order]
    duty = np.array([lv.duty for lv in levels])
    if torques is None:
        torque = np.array([cfg.k_nominal_nm_per_rad * abs(lv.theta_rad) for lv in levels])
    else:
        torque = np.array([torques[i] for i in order])
    for lv in levels:
        if not lv.settled:
            warn.append(
                f"compartment {name}: the level at duty {lv.duty:.3f} never settled "
                f"within {cfg.settle_s:g} s (used its last window)"
            )
    active = torque > cfg.k_nominal_nm_per_rad * cfg.dead_zone_rad
    if not active.any():
        raise CalibrationError(
            f"compartment {name}: no level bent the segment (is it connected "
            f"and supplied? max |θ| = {math.degrees(torque.max()):.2f}°)"
        )
    first = int(np.argmax(active))
    used = active.copy()
    # saturation: stop at the knee, where a level adds less than saturation_gain_fraction of
    # the largest step between levels (the valves saturate; a cubic cannot follow the knee)
    gains = np.diff(torque)
    peak_gain = gains[first:].max() if len(gains) > first else 0.0
    for i in range(first + 1, len(levels)):
        if used[i] and torque[i] - torque[i - 1] < cfg.saturation_gain_fraction * peak_gain:
            used[i:] = False
            warn.append(
                f"compartment {name}: saturated from duty {duty[i]:.3f} "
                f"({torque[i - 1]:.3f} Nm); levels above it are left out"
            )
            break
    if used.sum() < 4:
        raise CalibrationError(
            f"compartment {name}: only {int(used.sum())} levels above the dead zone "
            f"(need ≥ 4 for a cubic; use more --levels or a lower --duty-min)"
        )
    u, t = duty[used], torque[used]
    # dead-zone edge: the first two active levels extrapolated to zero torque, kept between
    # the last level that did not bend and the first one that did
    slope = (u[1] - u[0]) / (t[1] - t[0])
    lower = duty[first - 1] if first > 0 else 0.0
    u0 = float(np.clip(u[0] - slope * t[0], lower, u[0]))
    t_fit, u_fit = np.concatenate([[0.0], t]), np.concatenate([[u0], u])
    p = Polynomial.fit(t_fit, u_fit, 3).convert()
    g = Polynomial.fit(u_fit, t_fit, 3).convert()
    t_max = float(t.max())
    grid = np.linspace(0.0, t_max, 400)
    if np.any(np.diff(p(grid)) <= 0):
        raise CalibrationError(
            f"compartment {name}: the fitted torque → PWM cubic is not monotonic on "
            f"[0, {t_max:.3f}] Nm (noisy or non-monotonic levels: check the data, add levels)"
        )
    resid = map_torque(p, t_max, u_fit) - t_fit
    trip = g(p(grid)) - grid
    m = CompartmentMap(
        torque_to_duty=tuple(float(c) for c in p.coef),
        duty_to_torque=tuple(float(c) for c in g.coef),
        torque_max_nm=t_max,
        dead_zone_duty=u0,
        duty_at_max=float(u[np.argmax(t)]),
        residual_rms_nm=float(np.sqrt(np.mean(resid**2))),
        residual_max_fraction=float(np.max(np.abs(resid)) / t_max),
        levels=tuple(
            (float(lv.duty), float(lv.theta_rad), float(tq), bool(lv.settled))
            for lv, tq in zip(levels, torque, strict=True)
        ),
    )
    return m, used.tolist(), float(np.max(np.abs(trip)) / t_max)


def map_torque(p: Polynomial, t_max: float, duty: np.ndarray) -> np.ndarray:
    """The torque the map ``p`` (torque → duty) gives each ``duty``, inverted numerically on a
    grid that extends past the range ``t_max`` (so the end points are not clamped); for the
    map's torque residuals at the measured points."""
    wide = np.linspace(0.0, 1.3 * t_max, 600)
    wide = wide[: int(np.argmax(np.diff(p(wide)) <= 0)) or len(wide)]
    return np.interp(duty, p(wide), wide)


def step_response(
    t: np.ndarray,
    t_on: float,
    t_off: float,
    tau_cmd: float,
    k: float,
    d: float,
    tau_fill: float,
    tau_vent: float,
    theta0: float,
    load: np.ndarray | None = None,
) -> np.ndarray:
    """θ(t) of the model in the module docstring, integrated exactly per sample interval;
    ``load`` (Nm per sample, gravity's :math:`G_s(q(t))`) opposes the torque."""
    theta = np.empty_like(t)
    a, th = 0.0, theta0
    t_prev = t[0]
    for i, ti in enumerate(t):
        dt = ti - t_prev
        t_prev = ti
        on = t_on <= ti < t_off
        if dt > 0:
            # actuator: exact first-order over dt
            target, tau_a = (1.0, tau_fill) if on else (0.0, tau_vent)
            a_new = target + (a - target) * math.exp(-dt / tau_a)
            torque = tau_cmd * 0.5 * (a + a_new) - (load[i] if load is not None else 0.0)
            th_ss = torque / k
            th = th_ss + (th - th_ss) * math.exp(-dt * k / d)
            a = a_new
        theta[i] = th
    return theta


def fit_step(
    t: np.ndarray,
    theta: np.ndarray,
    t_on: float,
    t_off: float,
    tau_cmd: float,
    load: np.ndarray | None = None,
) -> dict[str, float]:
    """Least-squares K, D and the actuator lags from one step's rise and fall (``load``:
    gravity's torque on the segment at each sample, :func:`step_response`)."""
    theta0 = float(np.median(theta[t < t_on])) if np.any(t < t_on) else 0.0

    def residual(x: np.ndarray) -> np.ndarray:
        k, d, tf, tv = x
        return step_response(t, t_on, t_off, tau_cmd, k, d, tf, tv, theta0, load) - theta

    x0 = np.array([1.0, 0.2, 0.1, 0.1])
    res = least_squares(
        residual, x0, bounds=([0.05, 0.005, 0.005, 0.005], [20, 5, 2, 2]), x_scale=x0
    )
    dof = max(len(t) - len(x0), 1)
    sigma2 = float(res.fun @ res.fun) / dof
    try:
        cov = np.linalg.inv(res.jac.T @ res.jac) * sigma2
        std = np.sqrt(np.clip(np.diag(cov), 0, None))
    except np.linalg.LinAlgError:
        std = np.full(4, math.nan)
    k, d, tf, tv = res.x
    return {
        "K": float(k),
        "K_std": float(std[0]),
        "D": float(d),
        "D_std": float(std[1]),
        "tau_fill_s": float(tf),
        "tau_vent_s": float(tv),
        "rms_rad": float(np.sqrt(np.mean(res.fun**2))),
        "torque_nm": float(tau_cmd),
    }


def _events(src: SessionFile, prefix: str) -> list[dict[str, Any]]:
    return [
        json.loads(e["message"]) | {"kind": e["kind"]}
        for _, _, e in src.decoded("/events")
        if e["kind"].startswith(prefix)
    ]


def _curvature_series(src: SessionFile, t0_ns: int) -> tuple[np.ndarray, np.ndarray]:
    """(pose time s from t0, curvature rad) of every valid mocap frame."""
    rows = [
        ((log - (c["latency_s"] or 0.0) * 1e9 - t0_ns) * 1e-9, c["curvature_rad"])
        for log, _, c in src.decoded("/curvature")
        if c["valid"]
    ]
    if not rows:
        raise CalibrationError(f"{src.path}: no valid mocap curvature in the file")
    arr = np.array(rows)
    return arr[:, 0], arr[:, 1]


def _truth_torque(
    src: SessionFile, t0_ns: int, segment: int = 1
) -> tuple[np.ndarray, np.ndarray] | None:
    """The twin's true torque on ``segment`` (1-based) over time, s from t0 (None: not a
    twin session)."""
    rows = [
        ((log - t0_ns) * 1e-9, v["torques_nm"][segment - 1] if segment > 1 else v["torque_nm"])
        for log, _, v in src.decoded("/twin/truth")
    ]
    if not rows:
        return None
    arr = np.array(rows)
    return arr[:, 0], arr[:, 1]


def fit_session(src: SessionFile, cfg: CalibrationConfig) -> FitReport:
    """The calibration from a recorded step experiment (live and ``--from`` both call this)."""
    ticks = src.decoded("/tick")
    if not ticks:
        raise CalibrationError(f"{src.path}: no ticks: not a recording")
    t0_ns = ticks[0][2]["scheduled_ns"]
    t_curv, curv = _curvature_series(src, t0_ns)
    warn: list[str] = [f"{e['compartment']}: {e['message']}" for e in _events(src, "calib_warn")]
    segment = int(src.session_metadata().get("calibration_segment", 1))
    off_table = cfg.mounting != "table"
    if off_table:  # every segment's own curvature: the vented ones carry gravity's signal
        t_curv, q_all = gravity.segment_series(src, t0_ns, t_curv, curv)
        curv = q_all[:, segment - 1]
    levels: dict[str, list[Level]] = {}
    level_q: dict[str, list[list[float]]] = {}
    for e in _events(src, "calib_level"):
        sel = (t_curv > e["t_end_s"] - e["window_s"]) & (t_curv <= e["t_end_s"])
        theta = float(np.mean(curv[sel])) if sel.any() else math.nan
        levels.setdefault(e["compartment"], []).append(Level(e["duty"], theta, e["settled"]))
        if off_table:
            q_mean = q_all[sel].mean(axis=0) if sel.any() else np.full(q_all.shape[1], math.nan)
            level_q.setdefault(e["compartment"], []).append(q_mean.tolist())
    if not levels:
        raise CalibrationError(f"{src.path}: no calibration levels (not a calibrate-pwm session)")
    grav: GravityFit | None = None
    torques: dict[str, list[float]] = {}
    if off_table:
        chain = gravity.chain_of(cfg, q_all.shape[1])
        steady = [q for qs in level_q.values() for q in qs if all(map(math.isfinite, q))]
        beta, beta_std = gravity.identify(chain, segment - 1, steady, cfg.k_nominal_nm_per_rad)
        grav = GravityFit(cfg.mounting, cfg.tilt_rad, tuple(beta), tuple(beta_std))
        for name, qs in level_q.items():
            g = gravity.load(chain, segment - 1, beta, np.array(qs))
            sign = 1.0 if name == "A" else -1.0
            torques[name] = [
                sign * (cfg.k_nominal_nm_per_rad * lv.theta_rad + gi)
                for lv, gi in zip(levels[name], g, strict=True)
            ]
    maps, used, trip = {}, {}, {}
    for name, lv in sorted(levels.items()):
        maps[name], used[name], trip[name] = fit_compartment(lv, cfg, name, warn, torques.get(name))
    steps: dict[str, dict[str, float]] = {}
    starts = {e["compartment"]: e for e in _events(src, "calib_step_start")}
    vents = {e["compartment"]: e for e in _events(src, "calib_vent_end")}
    ends = {e["compartment"]: e for e in _events(src, "calib_step_end")}
    truth = _truth_torque(src, t0_ns, segment)
    for name, start in starts.items():
        if name not in ends or name not in vents or name not in maps:
            continue
        t_on, t_off, t_end = start["t_s"], ends[name]["t_s"], vents[name]["t_s"]
        sel = (t_curv >= t_on - 0.5) & (t_curv <= t_end)
        tau_cmd = maps[name].torque(max(start["duty"]))
        sign = 1.0 if name == "A" else -1.0
        load = None
        if grav is not None:  # gravity opposes A's torque as it does +θ: in A's direction
            load = sign * gravity.load(chain, segment - 1, grav.mgl_nm, q_all[sel])
        fit = fit_step(t_curv[sel], sign * curv[sel], t_on, t_off, tau_cmd, load)
        if truth is not None:
            tt, tq = truth
            on = (tt > t_on + 0.6 * (t_off - t_on)) & (tt < t_off)
            true_tau = abs(float(np.mean(tq[on])))
            f2 = fit_step(t_curv[sel], sign * curv[sel], t_on, t_off, true_tau, load)
            fit |= {"K_true_torque": f2["K"], "D_true_torque": f2["D"], "true_torque_nm": true_tau}
        steps[name] = fit
    if steps:
        stiffness, damping = _pooled(steps, "K"), _pooled(steps, "D")
        tau_a = float(np.mean([s["tau_fill_s"] for s in steps.values()]))
    else:
        warn.append("no torque step in the file: K and D not identified (nominal K, D = nan)")
        stiffness = Estimate(cfg.k_nominal_nm_per_rad, math.nan)
        damping, tau_a = Estimate(math.nan, math.nan), math.nan
    for w in warn:
        warnings.warn(w, CalibrationWarning, stacklevel=2)
    meta = src.session_metadata()
    calibration = Calibration(
        compartments=_complete(maps),
        stiffness_nm_per_rad=stiffness,
        damping_nms_per_rad=damping,
        k_nominal_nm_per_rad=cfg.k_nominal_nm_per_rad,
        max_duty=float(meta.get("rig", {}).get("max_duty", 1.0)),
        actuator_tau_s=tau_a,
        gravity=grav,
        info={
            "source": str(src.path),
            "rig": meta.get("rig", {}),
            "recorded": meta.get("start_time_utc", ""),
            "software": meta.get("software", ""),
            "git_commit": meta.get("git_commit", ""),
            "warnings": warn,
        },
    )
    return FitReport(calibration, levels, used, trip, steps, warn)


def _pooled(steps: dict[str, dict[str, float]], key: str) -> Estimate:
    """The compartments' mean of ``key``; its std pools their fit stds and their spread."""
    x = np.array([s[key] for s in steps.values()])
    var = np.mean([s[f"{key}_std"] ** 2 for s in steps.values()]) + x.var()
    return Estimate(float(x.mean()), float(np.sqrt(var)))


def _complete(maps: dict[str, CompartmentMap]) -> dict[str, CompartmentMap]:
    """A calibration always has A and B; an uncalibrated compartment gets a map that vents."""
    vent = CompartmentMap((0.0,), (0.0,), 0.0, 1.0, 1.0)
    return {"A": maps.get("A", vent), "B": maps.get("B", vent)}
