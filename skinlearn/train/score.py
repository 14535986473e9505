"""Scoring a model on blocks: predictions and RMSE in degrees over the valid rows.

Every block runs from the model's initial state. :func:`predict` runs the blocks side by side
as padded sequences (fast; used for α validation and the training report). :func:`predict_steps`
runs each block alone, one tick at a time through :meth:`CurvatureLSTM.step` with (h, c)
carried by the caller — exactly as the deployed estimator will.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np
import torch

from skinlearn.train.data import Block, stack_inputs
from skinlearn.train.model import CurvatureEnsemble, Estimator


@contextmanager
def torch_settings(threads: int = 1, deterministic: bool = True) -> Iterator[None]:
    """Run with ``threads`` intra-op threads and deterministic kernels, then restore the
    process's settings (a library call should not change them for its caller)."""
    before = torch.get_num_threads(), torch.are_deterministic_algorithms_enabled()
    torch.set_num_threads(threads)
    torch.use_deterministic_algorithms(deterministic)
    try:
        yield
    finally:
        torch.set_num_threads(before[0])
        torch.use_deterministic_algorithms(before[1])


def rmse_deg(
    blocks_: list[Block], preds: list[np.ndarray], truth: list[np.ndarray] | None = None
) -> float:
    """Root-mean-square error in degrees over the valid rows of all blocks (NaN if none), and
    over every output of a model with several; ``truth`` replaces the blocks' ``y_rad`` (one
    output's column of them)."""
    ys = truth if truth is not None else [b.y_rad for b in blocks_]
    err = [p[b.valid] - y[b.valid] for b, p, y in zip(blocks_, preds, ys, strict=True)]
    e = np.concatenate(err) if err else np.array([])
    return math.degrees(float(np.sqrt(np.mean(e**2)))) if len(e) else math.nan


def _per_block(y: torch.Tensor, blocks_: list[Block]) -> list[np.ndarray]:
    """Padded outputs (S, L, …) back to one array per block."""
    return [y[i, : len(b)].double().numpy() for i, b in enumerate(blocks_)]


@torch.no_grad()
def predict(model: Estimator, blocks_: list[Block]) -> list[np.ndarray]:
    """Full-sequence predictions (rad) per block, all blocks in one padded batch (an
    ensemble's: the members' mean)."""
    if not blocks_:
        return []
    was_training = model.training
    model.eval()
    y, _ = model(stack_inputs([b.x for b in blocks_]))
    model.train(was_training)
    return _per_block(y, blocks_)


@torch.no_grad()
def predict_spread(
    model: CurvatureEnsemble, blocks_: list[Block]
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Full-sequence mean and σ̂ (rad) per block of an ensemble, in one padded batch."""
    if not blocks_:
        return [], []
    model.eval()
    mean, sigma = model.spread(model.forward_members(stack_inputs([b.x for b in blocks_]))[0])
    return _per_block(mean, blocks_), _per_block(sigma, blocks_)


@torch.no_grad()
def predict_steps(
    model: Estimator, blocks_: list[Block]
) -> tuple[list[np.ndarray], list[np.ndarray] | None]:
    """Step-by-step predictions (rad) per block: batch 1, state carried tick to tick; and an
    ensemble's σ̂ per tick (rad; None for a single model)."""
    model.eval()
    out, sigmas = [], []
    shape = () if model.n_outputs == 1 else (model.n_outputs,)
    for b in blocks_:
        state = model.initial_state(1)
        x = torch.from_numpy(b.x)
        y, s = np.empty((len(b), *shape)), np.empty((len(b), *shape))
        for t in range(len(b)):
            if isinstance(model, CurvatureEnsemble):
                q, sig, state = model.step_spread(x[t : t + 1], state)
                s[t] = sig[0].numpy()
            else:
                q, state = model.step(x[t : t + 1], state)
            y[t] = q[0].numpy()
        out.append(y)
        sigmas.append(s)
    return out, sigmas if isinstance(model, CurvatureEnsemble) else None


def coverage(blocks_: list[Block], preds: list[np.ndarray], sigmas: list[np.ndarray]) -> float:
    """The share of valid rows whose error lies within ±2σ̂ (NaN if no row is valid)."""
    inside = [
        np.abs(p[b.valid] - b.y_rad[b.valid]) <= 2 * s[b.valid]
        for b, p, s in zip(blocks_, preds, sigmas, strict=True)
    ]
    n = sum(len(i) for i in inside)
    return float(sum(int(i.sum()) for i in inside)) / n if n else math.nan
