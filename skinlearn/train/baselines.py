"""Two scikit-learn references for the LSTM, fitted on the same train rows and chosen on β the
same way the LSTM's hidden size is:

- **static polynomial**: curvature = polynomial of the *current* inputs (PWM, raw strain),
  degree 1–5; it cannot represent hysteresis, relaxation or actuator lag.
- **lagged ridge (NARX-style)**: curvature = polynomial of the inputs at a few past times
  (``LAG_TIMES_S``, 0 to 0.8 s: the pneumatic and bending time constants, each rounded to the
  nearest row; times that round to the same row count once), degree 1–3 (higher
  degrees are skipped when the expansion would exceed ``MAX_FEATURES`` columns). It uses no
  past *outputs*: at deployment there is no measured curvature to feed back, so this is the
  input-only (NFIR) form of NARX.

Inputs are standardised, expanded, standardised again and fitted by ridge regression
(``RIDGE_ALPHA``). Each block is lagged on its own; before a block's first row the first row is
repeated. Invalid rows are never fitted or scored.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np
from sklearn.linear_model import Ridge
from sklearn.pipeline import Pipeline, make_pipeline
from sklearn.preprocessing import PolynomialFeatures, StandardScaler

from skinlearn.train.data import Block
from skinlearn.train.score import rmse_deg

LAG_TIMES_S = (0.0, 0.05, 0.1, 0.2, 0.4, 0.8)
STATIC_DEGREES = (1, 2, 3, 4, 5)
NARX_DEGREES = (1, 2, 3)
MAX_FEATURES = 1000
RIDGE_ALPHA = 1.0


OUT_OF_DICT = ("name", "predictions")


@dataclass(frozen=True)
class BaselineResult:
    name: str
    setting: str  # the hyper-parameter chosen on β
    alpha_rmse_deg: float
    beta_rmse_deg: float
    test_rmse_deg: float | None
    fit_s: float
    predictions: dict[str, list[np.ndarray]] = field(default_factory=dict, repr=False)

    def to_dict(self) -> dict[str, Any]:
        """metrics.json's entry (keyed by the name; the predictions stay out)."""
        return {f.name: getattr(self, f.name) for f in fields(self) if f.name not in OUT_OF_DICT}


def lag(x: np.ndarray, lags: tuple[int, ...]) -> np.ndarray:
    """(T, F) → (T, F·len(lags)): column block k holds x delayed by lags[k] rows (edge-padded)."""
    rows = np.maximum(np.arange(len(x))[:, None] - np.asarray(lags), 0)  # (T, lags)
    return np.concatenate([x[rows[:, k]] for k in range(len(lags))], axis=1)


Transform = Callable[[np.ndarray], np.ndarray]


def _design(bs: list[Block], transform: Transform) -> tuple[np.ndarray, np.ndarray]:
    xs = [transform(b.x.astype(np.float64))[b.valid] for b in bs]
    ys = [b.y_rad[b.valid] for b in bs]
    return np.concatenate(xs), np.concatenate(ys)


def _predict(model: Pipeline, bs: list[Block], transform: Transform) -> list[np.ndarray]:
    return [model.predict(transform(b.x.astype(np.float64))) for b in bs]


def n_poly_features(n_inputs: int, degree: int) -> int:
    return math.comb(n_inputs + degree, degree) - 1


def fit_select(
    name: str,
    split: dict[str, list[Block]],
    transform: Transform,
    degrees: tuple[int, ...],
    describe: str,
) -> BaselineResult:
    """Fit one pipeline per degree on train, keep the one with the smallest β RMSE (its
    ``setting``: ``describe`` with the degree put in)."""
    t0 = time.perf_counter()
    x_train, y_train = _design(split["train"], transform)
    best: tuple[float, int, Pipeline] | None = None
    for degree in degrees:
        if degree > 1 and n_poly_features(x_train.shape[1], degree) > MAX_FEATURES:
            continue
        model = make_pipeline(
            StandardScaler(),
            PolynomialFeatures(degree, include_bias=False),
            StandardScaler(),
            Ridge(alpha=RIDGE_ALPHA),
        )
        model.fit(x_train, y_train)
        beta = rmse_deg(split["beta"], _predict(model, split["beta"], transform))
        if best is None or beta < best[0]:
            best = (beta, degree, model)
    assert best is not None
    _, degree, model = best
    preds = {s: _predict(model, bs, transform) for s, bs in split.items() if bs}
    return BaselineResult(
        name=name,
        setting=describe.format(degree),
        alpha_rmse_deg=rmse_deg(split["alpha"], preds["alpha"]),
        beta_rmse_deg=rmse_deg(split["beta"], preds["beta"]),
        test_rmse_deg=rmse_deg(split["test"], preds["test"]) if split.get("test") else None,
        fit_s=time.perf_counter() - t0,
        predictions=preds,
    )


def lag_rows(rate_hz: float) -> tuple[int, ...]:
    """The distinct row delays nearest to ``LAG_TIMES_S`` at ``rate_hz`` (at a low rate several
    lag times round to the same row: 0 and 0.05 s are both row 0 at 10 Hz)."""
    return tuple(sorted({round(t * rate_hz) for t in LAG_TIMES_S}))


def describe_lags(lags: tuple[int, ...], rate_hz: float) -> str:
    """``"5 lags (0, 1, 2, 4, 8 rows) to 0.8 s"``: what the model really sees."""
    rows = ", ".join(str(d) for d in lags)
    return f"{len(lags)} lags ({rows} rows) to {max(lags) / rate_hz:.3g} s"


def run_baselines(split: dict[str, list[Block]], rate_hz: float) -> list[BaselineResult]:
    """Both baselines on the blocks of a dataset (keys train, alpha, beta and maybe test)."""
    lags = lag_rows(rate_hz)
    narx = f"degree {{}}, {describe_lags(lags, rate_hz)}"
    return [
        fit_select("static polynomial", split, lambda x: x, STATIC_DEGREES, "degree {}"),
        fit_select("lagged ridge (NARX)", split, lambda x: lag(x, lags), NARX_DEGREES, narx),
    ]
