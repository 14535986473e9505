"""Every training option, its default and what it means (the one source of defaults).

Two training modes share one loop (``skinlearn.train.loop``):

- ``tbptt`` (default): each contiguous train block is cut into pieces, ``batch`` pieces run side
  by side, and each iteration is ``window`` time steps of truncated back-propagation through
  time with the LSTM state carried from one window to the next (detached). An *epoch* is one
  pass over every training sample: about ``N / (batch · window)`` iterations (20 on the
  paper-scale uni set, the burn-in rows padding the pieces).
- ``matlab``: what MATLAB's ``trainNetwork`` does with a handful of long sequences: every train
  block is one sequence, padded on the right to the longest, all in one mini-batch, so one
  iteration is one full-sequence BPTT pass and an epoch is one iteration.

Validation on α counts ``val_every`` *epochs* by default, in both modes. In MATLAB mode that is
exactly the paper's "validation frequency 25 (iterations)", because there an iteration is an
epoch (sources §9). In TBPTT mode 25 iterations are about 1.25 epochs, and the paper's numbers
read as iterations stop training far too early (measured in ``docs/training.md``);
``val_unit="iteration"`` gives that literal reading for comparison.

The defaults are the TBPTT trainer that meets issue 6's targets on the twin; they differ from
the paper's settings in ``lr``, ``lr_drop``, ``dropout``, ``ema``, ``learn_init``, ``burn_in``,
``val_every`` and ``min_delta`` (each attribute says why). :meth:`TrainConfig.paper` is the
paper's recipe as MATLAB ran it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Any, Literal, get_args, get_origin, get_type_hints

from skinlearn.config import bounded, check_ranges

Mode = Literal["tbptt", "matlab"]
ValUnit = Literal["epoch", "iteration"]
Init = Literal["matlab", "torch"]
StopOn = Literal["alpha", "alpha+beta"]
LinearInit = Literal["auto", "zero", "lstsq"]


@dataclass(frozen=True)
class TrainConfig:
    """Options of one training run (saved as ``config.json`` beside the weights).

    Attributes:
        hidden: LSTM hidden units H (the paper chose 30 by β-validation RMSE).
        dropout: dropout rate on the (normalised) inputs. The paper used 0.1; the default is 0:
            on the twin, input dropout 0.1 stops H = 30 at ≈ 0.47° test RMSE (it destroys
            exact PWM and strain samples and shifts the input scale between training and
            use), without it the same model reaches ≈ 0.31° (docs/training.md).
        init: "matlab" — MATLAB's default initialisers (Glorot input weights, orthogonal
            recurrent weights, forget-gate bias 1, zero other biases) — or "torch" (uniform
            ±1/√H), which trains far more slowly here.
        linear_path: add a linear map of the normalised inputs to the LSTM's output
            (:class:`skinlearn.train.model.CurvatureLSTM`); off: the paper's network.
        linear_init: where the linear path starts. "lstsq": the least-squares line through
            the valid train rows, the head's weights zero, so training starts at the static
            linear fit and the LSTM learns the residual; "zero": the path off, learnt with the
            rest; "auto" (default): the line if it predicts α and β pooled better than the
            train rows' mean does, else zero — a start that validation scores worse than
            knowing nothing extrapolates badly (juneduke cross: the line reads 12° on α).
            Measured in docs/training.md ("Real data").
        learn_init: learn the state (h, c) a session starts from instead of starting from
            zero (MATLAB). From zero, the first outputs of every session are off by up to 20°
            for ~0.2 s; a deployed estimator starts from the learned state (it is part of the
            weights).

        lr: Adam learning rate. The paper's (MATLAB's default) is 1e-3; the default 2e-3 is
            measured on the pipeline's paper-scale uni twin data with the other defaults: H = 30
            stops after 54–70 s at 0.288° test RMSE (seed 0; seed 1: 62 s, 0.269°), where 1e-3
            needs 184 s for 0.256° with a 1 % gain, or stops after 52 s at 0.347° with 2 %.
        weight_decay: L2 regularisation 1e-4, *coupled* (added to the gradient, torch
            ``Adam(weight_decay=…)``), as MATLAB's L2Regularization is, not AdamW; applied to
            weights only (MATLAB's BiasL2Factor is 0).
        lr_drop: after the early-stopping patience first runs out, multiply the learning rate
            by this and continue from the best weights with the patience reset; 1 turns the
            drop off (the paper's constant rate). See ``lr_drops``. Default 0.3, twice:
            measured on the pipeline's own paper-scale twin data (record → dataset build),
            H = 30 uni goes from 0.372° test RMSE in 25 s (constant rate) to 0.307° in 71 s,
            bi from 0.459° to 0.373° in 84 s.
        lr_drops: how many such drops before training stops for good (default 2).
        grad_clip: clip the global gradient norm to this (0: off, MATLAB's default Inf).
        ema: validate and keep an exponential moving average of the weights with this decay
            per iteration (0: off, the weights themselves, as MATLAB does). At a constant rate
            Adam's iterates jitter by ±0.1° in α RMSE from one validation to the next; the
            average (horizon ≈ 200 iterations ≈ 11 epochs) removes that, so early stopping
            sees a smooth curve.

        mode: "tbptt" or "matlab" (module docstring).
        window: TBPTT: time steps per iteration (gradients flow back at most this far; the
            state flows on). 128 steps = 1.5 s at 85 Hz, several times the actuator and
            bending time constants. Ignored in MATLAB mode.
        batch: TBPTT: pieces run side by side per iteration; the train blocks are cut into
            about this many pieces in total. Ignored in MATLAB mode (all blocks in one batch).
        burn_in: TBPTT: rows of input before a piece that does not begin its block, run only
            to warm the state (not in the loss). Without it such pieces start from the
            session-start state in mid-motion, which teaches the model a start-up it never
            sees in use. Ignored in MATLAB mode.

        stop_on: what early stopping and the kept weights are judged on: "alpha" (the
            paper's α split) or "alpha+beta" (the RMSE over α and β pooled). On the twin α is
            as varied as β; on a chronological split of a short real recording it may be one
            quiet stretch (juneduke chrono: α's angle spans 8° with a standard deviation of
            0.67°, below the label noise), where the best α comes after 10 epochs of an
            underfitted model and stopping there costs 20 % on test (docs/training.md). The
            hidden size is then chosen on the same pooled RMSE.
        val_every: validate on α every this many ``val_unit``.
        val_unit: "epoch" (the paper's meaning in both modes) or "iteration" (MATLAB's literal
            counter; in TBPTT mode that stops early).
        patience: stop after this many validations in a row that did not improve α (MATLAB's
            ValidationPatience; a loss ≥ the best counts as not better).
        min_delta: with > 0, an α loss resets the patience only if it is at least this
            fraction below the loss at the last reset; the best weights are kept either way.
            0 is MATLAB's rule. With a smooth (averaged) curve that creeps down for hundreds of
            epochs, 0.02 stops once 5 validations (50 epochs) gain less than 2 % (at 0.01 the
            last, slowest phase runs on for ~800 epochs at about 1 % per 40 epochs).
        max_epochs: hard limit on passes over the training data.

        seed: seeds torch (weights) and numpy (piece order); same seed, same result.
        ensemble: K, the members of a seed ensemble: K models of each hidden size trained
            from seeds ``seed … seed + K − 1``, their outputs averaged; the hidden size is
            chosen on the ensemble's β RMSE, and the members' spread gives σ̂ (calibrated on
            α, :class:`skinlearn.train.model.CurvatureEnsemble`). 1: a single model.
        threads: torch intra-op threads. 1 is fastest here: an H = 30 LSTM step is too small
            to split, and on a loaded 2-core machine a second OpenMP thread that waits for a
            busy core makes training up to 100× slower (docs/training.md).
    """

    hidden: int = 30
    dropout: float = 0.0
    init: Init = "matlab"
    linear_path: bool = False
    linear_init: LinearInit = "auto"
    learn_init: bool = True

    lr: float = 2e-3
    weight_decay: float = 1e-4
    lr_drop: float = 0.3
    lr_drops: int = 2
    grad_clip: float = 0.0
    ema: float = 0.995

    mode: Mode = "tbptt"
    window: int = 128
    batch: int = 32
    burn_in: int = 256

    stop_on: StopOn = "alpha"
    val_every: int = 10
    val_unit: ValUnit = "epoch"
    patience: int = 5
    min_delta: float = 0.02
    max_epochs: int = 3000

    seed: int = 0
    ensemble: int = bounded(1, 1, 32)
    threads: int = 1

    def __post_init__(self) -> None:
        check_ranges(self)
        for f in fields(self):
            value, choices = getattr(self, f.name), _CHOICES.get(f.name)
            if isinstance(value, float) and not math.isfinite(value):
                raise ValueError(f"{f.name} must be a finite number, got {value}")
            if choices is not None and value not in choices:
                allowed = ", ".join(map(repr, choices))
                raise ValueError(f"{f.name} must be one of {allowed}, got {value!r}")
        positive = ("hidden", "window", "batch", "val_every", "patience", "max_epochs", "threads")
        for name in positive:
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        for name in ("dropout", "min_delta", "ema"):
            if not 0 <= getattr(self, name) < 1:
                raise ValueError(f"{name} must be in [0, 1), got {getattr(self, name)}")
        if self.lr <= 0 or self.weight_decay < 0 or self.grad_clip < 0 or self.burn_in < 0:
            raise ValueError("need lr > 0 and weight_decay, grad_clip, burn_in >= 0")
        if not 0 < self.lr_drop <= 1 or self.lr_drops < 0:
            raise ValueError("need 0 < lr_drop <= 1 and lr_drops >= 0")

    @classmethod
    def paper(cls, **changes: Any) -> TrainConfig:
        """The paper's recipe as MATLAB ran it (sources §1, §9): whole sequences, one iteration
        per epoch, dropout 0.1, zero initial state, no averaging, validation every 25
        iterations (= epochs) with patience 5 and MATLAB's stopping rule, a constant rate."""
        paper = cls(
            mode="matlab",
            dropout=0.1,
            learn_init=False,
            ema=0.0,
            burn_in=0,
            val_every=25,
            patience=5,
            min_delta=0.0,
            lr=1e-3,
            lr_drop=1.0,
            lr_drops=0,
        )
        return replace(paper, **changes)


# each Literal field's allowed values (the other fields take any value of their type)
_CHOICES = {
    name: get_args(hint)
    for name, hint in get_type_hints(TrainConfig).items()
    if get_origin(hint) is Literal
}
