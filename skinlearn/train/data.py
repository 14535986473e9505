"""From the dataset table to tensors: contiguous blocks, normalisation, TBPTT pieces.

A *block* is a maximal run of rows of one session with one split; it is always run as one
sequence from a zero LSTM state (so α, β and test are scored as a deployed estimator would be
started on them). Rows with ``valid`` false stay in the input sequence and get mask 0.

Normalisation is fitted on the train split only: the input means and standard deviations over
every train row, the target's over the valid train rows.

A model may have several outputs (one per segment of an n-segment robot: the manifest's
``target`` names them, comma-separated). With one target the ground truth is (T,) per block
and the normalised targets (S, L) per batch, as before; with n it is (T, n) and (S, L, n), and
the target statistics are one per output. ``valid`` is per row either way (a row is valid when
every output's ground truth is).
"""

from __future__ import annotations

import itertools
import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch

from skinlearn.data.schema import SPLITS, TARGET, DatasetError, Manifest
from skinlearn.data.table import read_dataset
from skinlearn.train import TrainError


@dataclass(frozen=True)
class Block:
    """One contiguous run of one session's rows in one split (raw units), optionally preceded
    by ``n_context`` rows of the same session that are run but never scored (valid false)."""

    session: str
    split: str
    t_s: np.ndarray  # (T,)
    x: np.ndarray  # (T, F) float32 raw inputs in feature order
    y_rad: np.ndarray  # (T,) float64 (n outputs: (T, n)), NaN where not valid
    valid: np.ndarray  # (T,) bool
    n_context: int = 0
    session_start: bool = True  # whether the first row (context included) begins the session

    def __len__(self) -> int:
        return len(self.t_s)


@dataclass(frozen=True)
class Normalisation:
    """z = (x − mean) / std per input; curvature = target_mean + target_std · output (one
    float each for one output, a tuple of one per output for several)."""

    features: tuple[str, ...]
    mean: tuple[float, ...]
    std: tuple[float, ...]
    target_mean: float | tuple[float, ...]
    target_std: float | tuple[float, ...]

    @property
    def outputs(self) -> int:
        return len(self.target_mean) if isinstance(self.target_mean, tuple | list) else 1

    def to_json(self) -> str:
        return json.dumps(asdict(self), indent=2)

    @classmethod
    def from_json(cls, text: str) -> Normalisation:
        back: dict[str, Any] = {  # lists back to tuples
            k: tuple(v) if isinstance(v, list) else float(v) for k, v in json.loads(text).items()
        }
        return cls(**back)


def load(folder: str | Path) -> tuple[pd.DataFrame, Manifest]:
    """Read a dataset folder and check its features exist in the table."""
    table, manifest = read_dataset(folder)
    if not manifest.features:
        raise DatasetError(f"{Path(folder) / 'manifest.json'}: lists no features")
    return table, manifest


def blocks(
    table: pd.DataFrame,
    features: tuple[str, ...],
    split: str | None,
    context: bool = False,
    target: str = TARGET,
) -> list[Block]:
    """Every block of ``split`` (None: every session whole, whatever its splits), with the
    inputs ``features`` and the ground truth ``target`` (a manifest's ``target``: one
    column, or several comma-separated, which gives (T, n) targets).

    With ``context``, each block also carries its session's earlier rows as unscored context,
    so that it is run from the session's start, as a deployed estimator would have been:
    α and β blocks follow their session's train block, and a model scored on them from a zero
    state in mid-motion would be judged on a start-up transient that deployment never has.
    """
    if split is not None and split not in SPLITS:
        raise TrainError(f"unknown split {split!r} (expected one of {SPLITS})")
    session = table["session"].to_numpy(object)
    key = session if split is None else session + "\0" + table["split"].to_numpy(object)
    starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
    ends = np.r_[starts[1:], len(table)]
    session_starts = np.flatnonzero(np.r_[True, session[1:] != session[:-1]])
    first = session_starts[np.searchsorted(session_starts, starts, side="right") - 1]
    x = table.loc[:, list(features)].to_numpy(np.float32)
    names = [t.strip() for t in target.split(",")]
    y = table[names[0] if len(names) == 1 else names].to_numpy(np.float64)
    valid = table["valid"].to_numpy(bool)
    if y.ndim == 2:  # a row is valid only where every output has its ground truth
        valid = valid & np.isfinite(y).all(axis=1)
    t = table["t_s"].to_numpy(np.float64)
    splits = table["split"].to_numpy(object)
    out = []
    for a0, a, b in zip(first, starts, ends, strict=True):
        if split is not None and splits[a] != split:
            continue
        c = a0 if context else a
        ok = valid[c:b].copy()
        ok[: a - c] = False
        out.append(
            Block(
                session=str(session[a]),
                split=str(splits[a]) if split is not None else "all",
                t_s=t[c:b],
                x=x[c:b],
                y_rad=np.where(ok if y.ndim == 1 else ok[:, None], y[c:b], np.nan),
                valid=ok,
                n_context=int(a - c),
                session_start=bool(c == a0),
            )
        )
    return out


def fit_normalisation(train: list[Block], features: tuple[str, ...]) -> Normalisation:
    """Input statistics over every train row, target statistics over the valid ones."""
    if not train or sum(len(b) for b in train) == 0:
        raise TrainError("the training split is empty")
    x = np.concatenate([b.x for b in train]).astype(np.float64)
    y = np.concatenate([b.y_rad[b.valid] for b in train])
    if len(y) < 2:
        raise TrainError("the training split has fewer than two valid rows")
    std = x.std(axis=0)
    std = np.where(std > 1e-12, std, 1.0)  # a constant input: leave it centred, unscaled
    y_mean, y_std = y.mean(axis=0), y.std(axis=0)
    y_std = np.where(y_std > 1e-12, y_std, 1.0)
    one = y.ndim == 1
    return Normalisation(
        features=features,
        mean=tuple(float(v) for v in x.mean(axis=0)),
        std=tuple(float(v) for v in std),
        target_mean=float(y_mean) if one else tuple(float(v) for v in y_mean),
        target_std=float(y_std) if one else tuple(float(v) for v in y_std),
    )


@dataclass(frozen=True)
class Piece:
    """A stretch of one block for training: inputs, targets, which rows are in the loss, and
    whether it begins where its session begins (only then does it start from the model's
    initial state as a deployed estimator does; other pieces start from a detached copy of it,
    after ``burn_in`` rows of warm-up)."""

    x: np.ndarray
    y_rad: np.ndarray
    in_loss: np.ndarray
    session_start: bool


@dataclass(frozen=True)
class Padded:
    """Sequences side by side, padded on the right: raw inputs, normalised targets, masks.

    ``x``: (S, L, F) raw inputs (the model normalises); ``z``: (S, L) normalised targets
    ((S, L, n) for n outputs; 0 where masked); ``mask``: (S, L) 1 where the row is in the
    loss; ``session_start``: (S,) whether each sequence begins a session.
    """

    x: torch.Tensor
    z: torch.Tensor
    mask: torch.Tensor
    session_start: torch.Tensor


def pad(pieces: list[Piece], norm: Normalisation) -> Padded:
    """Stack pieces, padding with each piece's last input and mask 0."""
    x = stack_inputs([p.x for p in pieces])
    length = x.shape[1]
    outputs = pieces[0].y_rad.shape[1:]  # () for one output, (n,) for n
    z = np.zeros((len(pieces), length, *outputs), np.float32)
    m = np.zeros((len(pieces), length), np.float32)
    mean, std = np.asarray(norm.target_mean), np.asarray(norm.target_std)
    for i, p in enumerate(pieces):
        n = len(p.x)
        finite = np.isfinite(p.y_rad) if not outputs else np.isfinite(p.y_rad).all(axis=1)
        ok = p.in_loss & finite
        rows = ok if not outputs else ok[:, None]
        z[i, :n] = np.where(rows, (np.nan_to_num(p.y_rad) - mean) / std, 0)
        m[i, :n] = ok
    starts = torch.tensor([p.session_start for p in pieces], dtype=torch.bool)
    return Padded(x, torch.from_numpy(z), torch.from_numpy(m), starts)


def stack_inputs(xs: list[np.ndarray]) -> torch.Tensor:
    """Raw inputs (T_i, F) side by side, (S, L, F), padded on the right with each one's last
    row (outputs past a sequence's end are ignored)."""
    length = max(len(x) for x in xs)
    out = np.empty((len(xs), length, xs[0].shape[1]), np.float32)
    for i, x in enumerate(xs):
        out[i, : len(x)], out[i, len(x) :] = x, x[-1]
    return torch.from_numpy(out)


def whole(blocks_: list[Block]) -> list[Piece]:
    """Each block as one piece (MATLAB mode, α validation)."""
    return [Piece(b.x, b.y_rad, b.valid, b.session_start) for b in blocks_]


def cut_pieces(blocks_: list[Block], n_pieces: int, burn_in: int) -> list[Piece]:
    """Cut the blocks into about ``n_pieces`` pieces of near-equal length (at least one per
    block, shares by the largest remainder). A piece that does not start its block gets up to
    ``burn_in`` preceding rows with mask 0, to warm the state."""
    lengths = np.array([len(b) for b in blocks_], float)
    share = lengths / lengths.sum() * max(n_pieces, len(blocks_))
    k = np.maximum(np.floor(share).astype(int), 1)
    extra = max(n_pieces, len(blocks_)) - int(k.sum())
    for i in np.argsort(-(share - np.floor(share)), kind="stable")[: max(extra, 0)]:
        k[i] += 1
    out = []
    for b, ki in zip(blocks_, k, strict=True):
        edges = np.linspace(0, len(b), ki + 1).round().astype(int)
        for a, e in itertools.pairwise(edges):
            s = max(0, a - burn_in)
            in_loss = b.valid[s:e].copy()
            in_loss[: a - s] = False
            out.append(Piece(b.x[s:e], b.y_rad[s:e], in_loss, b.session_start and s == 0))
    return out
