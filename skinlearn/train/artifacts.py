"""A trained model on disk, ``models/NAME/``:

================== ===================================================================
file                contents
================== ===================================================================
weights.pt          the best-α state_dict (LSTM, head, normalisation buffers; an ensemble's:
                    every member's under ``members.K.``, and ``sigma_scale``); loads with
                    ``torch.load(..., weights_only=True)``
last.pt             the state_dict at the last iteration (kept apart from the best)
config.json         the TrainConfig, the model's shape (``members``: K, 1 for one model)
                    and its input features
normalisation.json  the train-split input and target statistics (also in weights.pt)
metrics.json        α, β, train and test RMSE (degrees), baselines, iterations, wall time,
                    the dataset (absolute and relative to the model folder) and its
                    manifest's SHA-256
history.json        every α validation and the training loss of every iteration
loss_curve.png      training loss and α RMSE against iteration
prediction.png      raw strain, actuation, prediction vs truth (the paper's figure layout)
================== ===================================================================
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from skinlearn.config import json_safe
from skinlearn.data.schema import TARGET, default_unit
from skinlearn.train import TrainError
from skinlearn.train.data import Block
from skinlearn.train.model import CurvatureEnsemble, CurvatureLSTM, Estimator

if TYPE_CHECKING:
    from skinlearn.train.loop import TrainResult

WEIGHTS, LAST, CONFIG = "weights.pt", "last.pt", "config.json"
NORMALISATION, METRICS, HISTORY = "normalisation.json", "metrics.json", "history.json"
LOSS_PNG, PREDICTION_PNG = "loss_curve.png", "prediction.png"
FORMAT_VERSION = 1


def nonfinite(state: dict[str, torch.Tensor]) -> str | None:
    """The name of the first tensor of ``state`` holding a NaN or an infinity (None: none)."""
    for name, tensor in state.items():
        if tensor.is_floating_point() and not bool(torch.isfinite(tensor).all()):
            return name
    return None


def save(folder: str | Path, result: TrainResult) -> Path:
    """Write every artifact of ``result`` into ``folder`` (created if needed). A model whose
    weights or training losses are not finite is refused (nothing is written).

    metrics.json records the dataset twice: ``dataset`` as an absolute path and
    ``dataset_from_model`` relative to ``folder``, so that the dataset is found again from
    any working directory, and after model and data moved together."""
    folder = Path(folder)
    model = result.model
    for what, state in (("weights", model.state_dict()), ("last weights", result.last_state)):
        bad = nonfinite(state)
        if bad is not None:
            raise TrainError(f"{folder}: not saved: the {what} hold NaN or inf ({bad})")
    bad_loss = next((i for i, v in enumerate(result.losses) if not math.isfinite(v)), None)
    if bad_loss is not None:
        raise TrainError(
            f"{folder}: not saved: the training loss is {result.losses[bad_loss]} at "
            f"iteration {bad_loss + 1}"
        )
    folder.mkdir(parents=True, exist_ok=True)
    torch.save(model.state_dict(), folder / WEIGHTS)
    torch.save(result.last_state, folder / LAST)
    config = {
        "version": FORMAT_VERSION,
        "features": list(result.features),
        "model": model_shape(model),
        "train": asdict(result.config),
    }
    (folder / CONFIG).write_text(json.dumps(config, indent=2) + "\n")
    (folder / NORMALISATION).write_text(result.normalisation.to_json() + "\n")

    def history_of(r: TrainResult) -> dict[str, Any]:
        return {"validations": [asdict(v) for v in r.history], "loss": r.losses}

    history = history_of(result)
    if result.members:  # every member's, in seed order (the top level repeats the first's)
        history["members"] = [{"seed": r.config.seed, **history_of(r)} for r in result.members]
    (folder / HISTORY).write_text(json.dumps(json_safe(history)) + "\n")
    plot_loss(result, folder / LOSS_PNG)
    split = "test" if result.blocks.get("test") else "beta"
    block, pred = result.blocks[split][0], result.predictions[split][0]
    base = min(result.baselines, key=lambda b: b.beta_rmse_deg) if result.baselines else None
    plot_prediction(
        block,
        pred,
        result.features,
        folder / PREDICTION_PNG,
        title=f"{result.metrics['dataset_name']}: {split} session {block.session}, "
        f"H = {result.config.hidden}"
        + (f", ensemble of {len(result.members)}" if result.members else ""),
        extra=base.predictions[split][0] if base is not None else None,
        extra_label=base.name if base is not None else None,
        units=result.metrics.get("units"),
        inputs=result.metrics.get("inputs"),
        targets=str(result.metrics.get("target", TARGET)).split(","),
    )
    write_metrics(folder, result)  # last: a folder with metrics.json is complete
    return folder


def write_metrics(folder: Path, result: TrainResult) -> None:
    """metrics.json alone (:func:`save` writes it with the rest)."""
    dataset = Path(result.metrics["dataset"]).resolve()
    metrics = {
        **result.metrics,
        "dataset": str(dataset),
        "dataset_from_model": os.path.relpath(dataset, folder.resolve()),
    }
    (folder / METRICS).write_text(json.dumps(json_safe(metrics), indent=2) + "\n")


def model_shape(model: Estimator) -> dict[str, Any]:
    """config.json's ``model``: what :func:`build_model` needs to rebuild ``model``."""
    one = model.lstms[0] if isinstance(model, CurvatureEnsemble) else model
    return {
        "n_inputs": one.n_inputs,
        "hidden": one.hidden,
        "dropout": one.dropout.p,
        "linear_path": one.linear is not None,
        "members": model.size if isinstance(model, CurvatureEnsemble) else 1,
        "outputs": one.n_outputs,
    }


def build_model(shape: dict[str, Any]) -> Estimator:
    """An untrained model of config.json's ``model`` shape (``members`` absent: one model)."""
    members = int(shape.get("members", 1))
    if not 1 <= members <= 32:
        raise ValueError(f"members {members} not in [1, 32]")
    linear = bool(shape.get("linear_path", False))
    outputs = int(shape.get("outputs", 1))
    if not 1 <= outputs <= 8:
        raise ValueError(f"outputs {outputs} not in [1, 8]")
    one = [
        CurvatureLSTM(
            int(shape["n_inputs"]), int(shape["hidden"]), float(shape["dropout"]), linear, outputs
        )
        for _ in range(members)
    ]
    return one[0] if members == 1 else CurvatureEnsemble(one)


def load_model(folder: str | Path) -> tuple[Estimator, dict[str, Any]]:
    """The best-α model of ``folder`` (in eval mode) and its config.json."""
    folder = Path(folder)
    for name in (WEIGHTS, CONFIG):
        if not (folder / name).exists():
            raise TrainError(f"{folder / name}: missing (is {folder} a model saved by skinlearn?)")
    try:
        config = json.loads((folder / CONFIG).read_text())
        model = build_model(config["model"])
        if len(config["features"]) != model.n_inputs:
            raise KeyError("features")
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as e:
        raise TrainError(f"{folder / CONFIG}: not a skinlearn model config ({e})") from e
    try:
        state = torch.load(folder / WEIGHTS, weights_only=True)
        model.load_state_dict(state)
    except Exception as e:  # unpickling and shape errors come in several types
        raise TrainError(f"{folder / WEIGHTS}: cannot load ({e})") from e
    bad = nonfinite(state)
    if bad is not None:
        raise TrainError(f"{folder / WEIGHTS}: {bad} holds NaN or inf: not a usable model")
    model.eval()
    return model, config


def load_metrics(folder: str | Path) -> dict[str, Any]:
    path = Path(folder) / METRICS
    try:
        result = json.loads(path.read_text())
    except FileNotFoundError as e:
        raise TrainError(f"{path}: missing (is {folder} a model saved by skinlearn?)") from e
    except json.JSONDecodeError as e:
        raise TrainError(f"{path}: not JSON ({e})") from e
    if not isinstance(result, dict):
        raise TrainError(f"{path}: not a skinlearn metrics file")
    return result


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_loss(result: TrainResult, path: Path) -> Path:
    """Training loss per iteration (and its running mean) above α RMSE per validation; an
    ensemble's members each in their own colour."""
    plt = _pyplot()
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True, constrained_layout=True)
    runs = result.members or [result]
    for i, r in enumerate(runs):
        colour, tag = f"C{i % 10}", f"seed {r.config.seed}: " if result.members else ""
        loss = np.asarray(r.losses)
        it = np.arange(1, len(loss) + 1)
        if len(loss):
            k = max(1, len(loss) // 200)
            smooth = np.convolve(loss, np.ones(k) / k, mode="valid")
            if not result.members:
                ax1.semilogy(it, loss, lw=0.4, alpha=0.35, color=colour, label="per iteration")
            ax1.semilogy(it[k - 1 :], smooth, lw=1.2, color=colour, label=f"{tag}mean of {k}")
        ax2.plot([v.iteration for v in r.history], [v.alpha_rmse_deg for v in r.history], "o-",
                 ms=3, color=colour if result.members else "C1", label=f"{tag}α RMSE")  # fmt: skip
        best = r.metrics["best_iteration"]
        ax2.axvline(best, color=colour if result.members else "C2", ls="--", lw=1,
                    label=f"{tag}best (iteration {best})")  # fmt: skip
    ax1.set_ylabel("train half-MSE (normalised)")
    ax1.legend(loc="upper right", fontsize=7)
    ax2.set_ylabel("α RMSE (°)")
    ax2.set_xlabel("iteration")
    ax2.legend(loc="upper right", fontsize=7)
    cfg = result.config
    what = f"{len(runs)} members" if result.members else f"{result.metrics['iterations']} its"
    ax1.set_title(
        f"H = {cfg.hidden}, {cfg.mode}, validation every {cfg.val_every} {cfg.val_unit}(s), "
        f"patience {cfg.patience}: {what}",
        fontsize=9,
    )
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_prediction(
    block: Block,
    pred_rad: np.ndarray,
    features: tuple[str, ...],
    path: Path,
    title: str = "",
    extra: np.ndarray | None = None,
    extra_label: str | None = None,
    units: dict[str, str] | None = None,
    inputs: Sequence[str] | None = None,
    targets: Sequence[str] | None = None,
) -> Path:
    """(a) sensor signals, (b) actuation inputs (``inputs``; default the ``pwm_*`` features),
    (c) prediction vs ground truth, against time, each signal labelled with its unit
    (``units``, default by name: :func:`skinlearn.data.schema.default_unit`); the block's
    unscored context is left out. A model of several outputs shows each beside its truth,
    labelled by its target's name (``targets``, e.g. ``curvature_rad1``; default ``output i``)
    with its own RMSE."""
    k = block.n_context  # the unscored context is not shown
    t, x, valid = block.t_s[k:], block.x[k:], block.valid[k:]
    plt = _pyplot()
    fig, axes = plt.subplots(3, 1, figsize=(9, 7.5), sharex=True, constrained_layout=True)
    is_input = set(inputs) if inputs is not None else {f for f in features if f.startswith("pwm")}
    unit = {f: (units or {}).get(f) or default_unit(f) for f in features}
    for i, name in enumerate(features):
        ax = axes[1] if name in is_input else axes[0]
        ax.plot(t, x[:, i], lw=0.8, label=f"{name} [{unit[name]}]")
    for ax, kind, label in ((axes[0], False, "(a) sensor signals"),
                            (axes[1], True, "(b) actuation inputs")):  # fmt: skip
        shown = sorted({unit[f] for f in features if (f in is_input) == kind})
        ax.set_ylabel(", ".join(shown) or "—")
        ax.set_title(label if shown else f"{label}: none", fontsize=9, loc="left")
    truth = block.y_rad[k:].reshape(len(t), -1)
    pred = np.asarray(pred_rad)[k:].reshape(len(t), -1)
    base = extra[k:].reshape(len(t), -1) if extra is not None else None
    n = truth.shape[1]
    names = list(targets) if targets is not None and len(targets) == n else None
    for j in range(n):
        # one output: black truth, red LSTM, as in the paper's figures; several: one colour
        # per output, its truth solid and thin, its estimate dashed, each named by its target
        name = (names[j] if names else f"output {j + 1}") if n > 1 else ""
        tag = f"{name}: " if name else ""
        colour = f"C{j}" if n > 1 else None
        axes[2].plot(t, np.degrees(truth[:, j]), color=colour or "k", lw=1.0,
                     label=f"{tag}motion capture")  # fmt: skip
        if base is not None:
            axes[2].plot(t, np.degrees(base[:, j]), color=colour or "C7", lw=0.7, alpha=0.6,
                         ls=":", label=f"{tag}{extra_label or 'baseline'}")  # fmt: skip
        ok = valid & np.isfinite(truth[:, j])
        err = pred[ok, j] - truth[ok, j]
        rmse = math.degrees(float(np.sqrt(np.mean(err**2)))) if len(err) else math.nan
        axes[2].plot(t, np.degrees(pred[:, j]), color=colour or "C3", lw=0.9,
                     ls="--" if n > 1 else "-",
                     label=f"{tag}LSTM (RMSE {rmse:.2f}°)")  # fmt: skip
    axes[2].set_ylabel("degree of curvature (°)")
    axes[2].set_xlabel("time (s)")
    axes[2].set_title("(c) prediction from the learned model", fontsize=9, loc="left")
    for ax in axes:
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc="upper right", fontsize=8)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
