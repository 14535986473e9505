"""``skinlearn evaluate``: score a saved model on a dataset step by step with carried state (as
deployed, :func:`skinlearn.train.score.predict_steps`) and check that it agrees with the
full-sequence result (:func:`skinlearn.train.score.predict`). For an ensemble, also the share
of scored rows whose error lies within ±2σ̂ (σ̂ step by step, as deployed).

Context: a held-out block that does not start its session (the last 15 % of a recording, the
α and β blocks after a session's training rows) is by default run from its session's first
row, the earlier rows unscored (``context="session"``): the estimator's state is warmed as a
deployed estimator's would be, which starts at the session's first tick from the model's
initial state (``skinlearn run`` does). ``context="none"`` scores each block from the initial
state at its own first row instead (cold, in mid-motion). :attr:`Evaluation.context` says which
was done, and how many rows warmed the state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from skinlearn.data.schema import TARGET
from skinlearn.train import TrainError
from skinlearn.train.artifacts import load_model
from skinlearn.train.data import Block, blocks, load
from skinlearn.train.score import coverage, predict, predict_steps, rmse_deg, torch_settings

# step-by-step and full-sequence predictions must agree to this (degrees); float32 rounding
# differences between the two code paths are ~1e-5°
AGREEMENT_DEG = 1e-3


@dataclass(frozen=True)
class Evaluation:
    """The result of ``skinlearn evaluate``."""

    model: str
    data: str
    split: str
    rows: int
    valid_rows: int
    rmse_deg: float  # step by step, as deployed
    full_sequence_rmse_deg: float
    max_difference_deg: float  # step-by-step vs full-sequence, over every row
    sessions: dict[str, float] = field(default_factory=dict)  # step-by-step RMSE per session
    context: str = ""  # how each block's state was started (see the module docstring)
    context_rows: int = 0  # unscored rows run before the scored blocks, in all
    members: int = 1  # ensemble members (1: a single model)
    sigma_coverage_2: float | None = None  # share of valid rows with |error| <= 2σ̂
    sigma_median_deg: float | None = None  # median σ̂ over the valid rows
    blocks: list[Block] = field(default_factory=list, repr=False)
    predictions: list[np.ndarray] = field(default_factory=list, repr=False)


CONTEXTS = ("session", "none")


def score_blocks(
    table: pd.DataFrame,
    features: tuple[str, ...],
    split: str,
    target: str = TARGET,
    context: str = "session",
) -> tuple[str, list[Block]]:
    """The blocks ``evaluate`` scores: ``split`` ("auto": the test split if the dataset has
    one, else every session whole; "all": every session whole), each with its session's
    earlier rows as unscored context unless ``context`` is "none"."""
    if context not in CONTEXTS:
        raise TrainError(f"context must be one of {', '.join(CONTEXTS)}, got {context!r}")
    if split == "auto":
        split = "test" if (table["split"] == "test").any() else "all"
    return split, blocks(
        table, features, None if split == "all" else split, context == "session", target
    )


def describe_context(chosen: list[Block], context: str) -> str:
    """One line: how the scored blocks' state was started."""
    warmed = [b for b in chosen if b.n_context]
    cold = [b for b in chosen if not b.session_start]
    if warmed:
        rows = sum(b.n_context for b in warmed)
        rest = len(chosen) - len(warmed)
        return (
            f"{len(warmed)} of {len(chosen)} block(s) warmed on the {rows:,} earlier rows of "
            "their session (run from its first row, unscored)"
            + (f", {rest} whole session(s)" if rest else "")
            + ": from the model's initial state at the session's first row, as `run` starts"
        )
    if cold:
        return (
            f"{len(cold)} of {len(chosen)} block(s) started cold in mid-session (--context "
            "none): from the model's initial state at the block's first row"
        )
    return (
        "every block is a whole session: from the model's initial state at its first row, "
        "as `run` starts"
    )


def evaluate(
    model_dir: str | Path, data_dir: str | Path, split: str = "auto", context: str = "session"
) -> Evaluation:
    """Score a saved model on a dataset, step by step with carried state (as deployed), and
    check it agrees with the full-sequence result."""
    model, saved = load_model(model_dir)
    table, manifest = load(data_dir)
    features = tuple(saved["features"])
    if tuple(manifest.features) != features:
        raise TrainError(
            f"{model_dir} takes features {', '.join(features)} but {data_dir} has "
            f"{', '.join(manifest.features)}"
        )
    split, chosen = score_blocks(table, features, split, manifest.target, context)
    if not chosen or sum(int(b.valid.sum()) for b in chosen) == 0:
        raise TrainError(f"{data_dir}: no valid rows in split {split!r} to score")
    with torch_settings(threads=1):
        steps, sigmas = predict_steps(model, chosen)
        full = predict(model, chosen)
    diff = max(float(np.max(np.abs(s - f))) for s, f in zip(steps, full, strict=True))
    diff_deg = math.degrees(diff)
    if diff_deg > AGREEMENT_DEG:
        raise TrainError(
            f"step-by-step and full-sequence predictions differ by {diff_deg:.2e}° "
            f"(> {AGREEMENT_DEG}°): the saved model is not self-consistent"
        )
    sessions = {}  # in the order of their first block
    for name in dict.fromkeys(b.session for b in chosen):
        mine = [i for i, b in enumerate(chosen) if b.session == name]
        sessions[name] = rmse_deg([chosen[i] for i in mine], [steps[i] for i in mine])
    cover = median = None
    if sigmas is not None:
        cover = coverage(chosen, steps, sigmas)
        valid_sigma = np.concatenate([s[b.valid] for b, s in zip(chosen, sigmas, strict=True)])
        median = math.degrees(float(np.median(valid_sigma)))
    return Evaluation(
        model=str(model_dir),
        data=str(data_dir),
        split=split,
        rows=sum(len(b) for b in chosen),
        valid_rows=sum(int(b.valid.sum()) for b in chosen),
        rmse_deg=rmse_deg(chosen, steps),
        full_sequence_rmse_deg=rmse_deg(chosen, full),
        max_difference_deg=diff_deg,
        sessions=sessions,
        context=describe_context(chosen, context),
        context_rows=sum(b.n_context for b in chosen),
        members=getattr(model, "size", 1),
        sigma_coverage_2=cover,
        sigma_median_deg=median,
        blocks=chosen,
        predictions=steps,
    )
