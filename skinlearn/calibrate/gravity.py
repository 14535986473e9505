r"""Gravity in the calibration, for a robot that does not lie on a table.

The statics of the PCC model (docs/control.md, "n segments") at a steady level are, row by row,

.. math::  K_k\,q_k + \sum_i \Gamma_{ki}(q)\,\beta_i = \tau_k, \qquad
    \beta_i = m_i\,|g|\,L_i \ \text{(Nm)}

with :math:`\Gamma` of :meth:`skinlearn.sim.chain.Chain.gravity_regressor` (upper triangular:
a segment's weight loads it and every segment below it). In segment :math:`s`'s session every
other segment is vented, :math:`\tau_k = 0` for :math:`k \ne s`, so each vented row is an
equation without the unknown actuator torque:

.. math::  \sum_i \Gamma_{ki}(q_j)\,\beta_i = -K_{nom}\,q_{k,j}

for every vented :math:`k \ne s` and every level :math:`j`, in the calibration's torque
units (:math:`K_k = K_{nom}`, the convention that makes the level torques
:math:`K_{nom}\theta_{ss}` on a table). Linear least squares over every level gives the
:math:`\beta_i` these rows see, with their standard deviations from the residual; a
:math:`\beta_i` whose column is absent or whose std exceeds ``IDENTIFIED_STD_FRACTION`` of
it is *not identified* (NaN) and the fit is repeated without it. What that leaves out is a
segment's weight acting on itself alone, :math:`\Gamma_{ii}\beta_i`: hanging it is
:math:`\beta_i(q_i/12 - q_i^3/180 + \dots)`, a stiffness :math:`\beta_i/12` that no steady
state can tell from :math:`K_i` (1.3 % of the twin's K; the levels settle only to ~2 mNm, the
cubic part is ~1 mNm), so it stays in K, as on a table. The distal segments' weights on the
proximal ones — the lever arm that matters (twin, 2 segments hanging: segment 2's weight
stiffens segment 1 by ~15 %) — are what the vented rows identify.

The calibrated segment's level torques then have gravity taken out,
:math:`\tau_{s,j} = K_{nom}q_{s,j} + \sum_i \Gamma_{si}(q_j)\hat\beta_i` (identified
:math:`\hat\beta` only), and its torque step is fitted with the same load
:math:`\Gamma_s(q(t))\hat\beta` along the measured curvatures.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from skinlearn.calibrate import CalibrationError
from skinlearn.calibrate.experiment import CalibrationConfig
from skinlearn.kinematics import segment_curvatures
from skinlearn.record.inspect import SessionFile
from skinlearn.sim.chain import Chain, gravity_in_base

IDENTIFIED_STD_FRACTION = 0.2
"""A β whose standard deviation exceeds this fraction of it is not identified."""


def chain_of(cfg: CalibrationConfig, n: int) -> Chain:
    """The chain the fit uses: the configured lengths (equal ones when none are given: only
    the ratios enter Γ) and the mounting's in-plane gravity."""
    lengths = tuple(cfg.lengths_m) or (1.0,) * n
    if len(lengths) != n:
        raise CalibrationError(
            f"calibration lengths_m names {len(lengths)} segments, the rig has {n}"
        )
    return Chain(lengths, gravity_in_base(cfg.mounting, cfg.tilt_rad))


def segment_series(
    src: SessionFile, t0_ns: int, t_curv: np.ndarray, curv: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(time s from t0, every segment's curvature (F, n) in rad) of each mocap frame where
    every ring body is tracked; one segment: the base → tip series ``t_curv, curv``."""
    rig = src.session_metadata().get("rig", {})
    bodies = [str(b) for b in rig.get("bodies") or ()]
    if len(bodies) <= 2:
        return t_curv, curv[:, None]
    nx, ny, nz = (float(x) for x in rig.get("normal_in_base") or (0.0, 0.0, 1.0))
    times, rows = [], []
    for log, _, frame in src.decoded("/mocap"):
        seen = {b["name"]: b for b in frame["bodies"] if b.get("valid")}
        if not all(b in seen and None not in seen[b]["orientation"] for b in bodies):
            continue
        quats = [tuple(seen[b]["orientation"]) for b in bodies]
        q = segment_curvatures(quats, (nx, ny, nz))
        if all(math.isfinite(x) for x in q):
            times.append((log - (frame.get("latency_s") or 0.0) * 1e9 - t0_ns) * 1e-9)
            rows.append(q)
    if not rows:
        raise CalibrationError(f"{src.path}: no frame with every ring body tracked")
    return np.array(times), np.array(rows)


def identify(
    chain: Chain, segment: int, q_levels: Sequence[Sequence[float]], k_nominal: float
) -> tuple[list[float], list[float]]:
    """β (Nm) and its standard deviation per segment from the vented rows of the steady
    levels ``q_levels`` (each every segment's curvature, rad) of ``segment``'s (0-based)
    session; NaN where not identified (module docstring)."""
    n = chain.n
    rows, rhs = [], []
    for q in q_levels:
        gam = chain.gravity_regressor(q)
        for k in range(n):
            if k != segment:
                rows.append(gam[k])
                rhs.append(-k_nominal * q[k])
    beta, std = [math.nan] * n, [math.nan] * n
    if not rows:
        return beta, std
    a, b = np.array(rows), np.array(rhs)
    cols = [i for i in range(n) if np.abs(a[:, i]).max() > 1e-9]
    while cols:
        sub = a[:, cols]
        x, *_ = np.linalg.lstsq(sub, b, rcond=None)
        dof = max(len(b) - len(cols), 1)
        resid = sub @ x - b
        try:
            cov = np.linalg.inv(sub.T @ sub) * float(resid @ resid) / dof
            sd = np.sqrt(np.clip(np.diag(cov), 0.0, None))
        except np.linalg.LinAlgError:
            sd = np.full(len(cols), math.inf)
        ratio = np.where(x > 0, sd / np.maximum(np.abs(x), 1e-300), math.inf)
        worst = int(np.argmax(ratio))
        if ratio[worst] <= IDENTIFIED_STD_FRACTION:
            for c, v, e in zip(cols, x, sd, strict=True):
                beta[c], std[c] = float(v), float(e)
            break
        cols.pop(worst)
    return beta, std


def load(chain: Chain, segment: int, beta: Sequence[float], q: np.ndarray) -> np.ndarray:
    """The gravity torque :math:`\\sum_i \\Gamma_{si}(q)\\hat\\beta_i` on ``segment`` at each
    row of ``q`` (F, n), the identified β only (Nm)."""
    known = [(i, b) for i, b in enumerate(beta) if math.isfinite(b)]
    if not known:
        return np.zeros(len(q))
    gams = (chain.gravity_regressor(row.tolist())[segment] for row in q)
    return np.array([sum(gam[i] * b for i, b in known) for gam in gams], dtype=float)
