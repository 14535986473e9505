"""``skinlearn deploy``: export the estimator to ONNX, check it, bundle it for ``skinlearn run``.

The ONNX model is one tick of the estimator with its state outside (onnxruntime is stateless):

- inputs ``x`` float32 [1, F] (raw features: PWM duty, ADC counts, in the order of the
  metadata key ``features``), ``h`` and ``c`` float32 [1, 1, H];
- outputs ``y`` float32 [1, n] (curvature, rad: n = 1, or one per segment of a model with n
  outputs, metadata ``outputs`` n and ``target`` their names), ``h_out`` and ``c_out``; an
  ensemble's model (``members`` K > 1 in the metadata) also ``sigma`` float32 [1, n] (σ̂ per
  output, rad), and its state is the members' side by side ([1, 1, K·H], ``hidden_size``
  K·H).

The input and output normalisation are inside the graph, exported in eval mode (dropout is
the identity), so one ``nn.LSTM`` becomes one ONNX LSTM node. metadata_props carry the
features, units, rate, hidden size, the initial state, the dataset's manifest hash and the
model's metrics. After export: ``onnx.checker``, then step-by-step parity with the torch model
over a whole held-out session of the model's dataset (found from ``metrics.json``: relative to
the model folder, or its absolute path), or, when that dataset is not found, over
``SYNTHETIC_STEPS`` synthetic steps around the training inputs' statistics (the report says
which). The bundle appears only when every check passed.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import tempfile
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import onnx
import torch
from torch import nn

from skinlearn import __version__
from skinlearn.calibrate.pwm_map import Calibration
from skinlearn.config import ConfigError, dumps_toml, json_safe
from skinlearn.control.bundle import CONTROLLER_FILE, MODEL_FILE, calibration_file
from skinlearn.control.config import ControllerConfig
from skinlearn.control.estimator import OnnxEstimator
from skinlearn.data.schema import MANIFEST_FILE, TARGET, default_unit, manifest_hash
from skinlearn.data.table import read_dataset
from skinlearn.train.artifacts import load_metrics, load_model
from skinlearn.train.model import CurvatureEnsemble, CurvatureLSTM, Estimator

PARITY_TOLERANCE_RAD = 1e-5
SYNTHETIC_STEPS = 2000  # parity steps when the model's dataset is not found


class DeployError(ConfigError):
    """The model cannot be deployed (failed check, failed parity, bad input)."""


class OneStep(nn.Module):
    """One tick of :class:`CurvatureLSTM`: (x [1, F], h [1, 1, H], c [1, 1, H]) →
    (y [1, n], h_out, c_out)."""

    def __init__(self, model: CurvatureLSTM) -> None:
        super().__init__()
        self.model = model

    def forward(
        self, x: torch.Tensor, h: torch.Tensor, c: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        m = self.model
        z = (x - m.in_mean) / m.in_std
        out, (h_out, c_out) = m.lstm(z[:, None, :], (h, c))
        r = m.readout(out[:, 0, :], z)  # [1] for one output, [1, n] for n
        y = m.out_mean + m.out_std * (r[:, None] if r.dim() == 1 else r)
        return y, h_out, c_out


class EnsembleStep(nn.Module):
    """One tick of :class:`CurvatureEnsemble` as ONE LSTM of K·H units: (x [1, F],
    h [1, 1, K·H], c [1, 1, K·H]) → (y [1, n] the members' mean, h_out, c_out, sigma [1, n]).

    The members' weights are laid side by side: for each gate g (torch order i, f, g, o),
    rows g·K·H + k·H … of the input weights and biases are member k's rows g·H …, and the
    recurrent weights are block-diagonal (member k's H × H block at column k·H), so unit
    k·H + j of the fused cell evolves exactly as unit j of member k; the head maps K·H → K·n
    with block-diagonal rows (row k·n + i: member k's output i). One ONNX LSTM node runs
    faster than K small ones (measured in
    bench/control_tick.py), and the zeros add nothing: parity with the members is checked
    tick by tick like any model's."""

    def __init__(self, model: CurvatureEnsemble) -> None:
        super().__init__()
        k_, h_, f_, n_ = model.size, model.member_hidden, model.n_inputs, model.n_outputs
        self.model = model
        self.lstm = nn.LSTM(f_, k_ * h_, batch_first=True)
        self.head = nn.Linear(k_ * h_, k_ * n_)
        first = model.lstms[0]
        self.linear = nn.Linear(f_, k_ * n_, bias=False) if first.linear is not None else None
        with torch.no_grad():
            for p in (*self.lstm.parameters(), *self.head.parameters()):
                p.zero_()
            fused_ih, fused_hh, fused_bih, fused_bhh = self.lstm.all_weights[0]
            for k, m in enumerate(model.lstms):
                w_ih, w_hh, b_ih, b_hh = m.lstm.all_weights[0]
                cols = slice(k * h_, (k + 1) * h_)
                for g in range(4):
                    rows = slice((g * k_ + k) * h_, (g * k_ + k + 1) * h_)
                    own = slice(g * h_, (g + 1) * h_)
                    fused_ih[rows] = w_ih[own]
                    fused_hh[rows, cols] = w_hh[own]
                    fused_bih[rows] = b_ih[own]
                    fused_bhh[rows] = b_hh[own]
                rows_out = slice(k * n_, (k + 1) * n_)
                self.head.weight[rows_out, cols] = m.head.weight
                self.head.bias[rows_out] = m.head.bias
                if self.linear is not None and m.linear is not None:
                    self.linear.weight[rows_out] = m.linear.weight

    def forward(
        self, x: torch.Tensor, h: torch.Tensor, c: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        e = self.model
        first = e.lstms[0]
        z = (x - first.in_mean) / first.in_std
        out, (h_out, c_out) = self.lstm(z[:, None, :], (h, c))
        y = self.head(out[:, 0, :])
        if self.linear is not None:
            y = y + self.linear(z)
        y = y.reshape(1, e.size, e.n_outputs).transpose(1, 2)  # [1, n, K]
        q = first.out_mean.reshape(-1, 1) + first.out_std.reshape(-1, 1) * y  # rad
        mean, sigma = e.spread(q)  # [1, n] each
        return mean, h_out, c_out, sigma


@dataclass
class DeployReport:
    bundle: Path
    parity_max_rad: float
    parity_steps: int
    parity_inputs: str  # what the parity check ran on
    test_rmse_deg: float | None  # None: the model's dataset had no test split
    hidden: int  # the state's width (an ensemble's: K·H)
    features: tuple[str, ...]
    rate_hz: float
    members: int = 1
    outputs: int = 1
    calibrations: tuple[str, ...] = (calibration_file(1),)  # the bundle's calibration files


def export_onnx(model: Estimator, path: Path, metadata: dict[str, str]) -> onnx.ModelProto:
    """Write the one-step model to ``path`` with ``metadata`` in metadata_props; check it."""
    model = model.eval()
    ensemble = isinstance(model, CurvatureEnsemble)
    step = (EnsembleStep(model) if isinstance(model, CurvatureEnsemble) else OneStep(model)).eval()
    h0, c0 = model.initial_state(1)
    x = torch.zeros(1, model.n_inputs)
    args = (x, h0[None].contiguous(), c0[None].contiguous())
    outputs = ["y", "h_out", "c_out", *(["sigma"] if ensemble else [])]
    with torch.no_grad(), warnings.catch_warnings():
        # the exporter warns about tracing nn.LSTM's shape checks and batch sizes; the graph
        # is for batch 1 with the state as inputs, which is what those warnings ask for
        warnings.simplefilter("ignore")
        torch.onnx.export(
            step,
            args,
            str(path),
            input_names=["x", "h", "c"],
            output_names=outputs,
            opset_version=17,
            dynamo=False,
        )
    proto = onnx.load(str(path))
    for key, value in metadata.items():
        entry = proto.metadata_props.add()
        entry.key, entry.value = key, value
    onnx.checker.check_model(proto)
    onnx.save(proto, str(path))
    return proto


def find_dataset(model_dir: Path, metrics: dict[str, Any]) -> tuple[Path | None, list[Path]]:
    """The model's dataset folder, looked for relative to the model folder (as saved), then at
    its absolute path, then as recorded relative to the working directory (models saved
    before the relative path was kept); and every place tried."""
    tried: list[Path] = []
    if metrics.get("dataset_from_model"):
        tried.append(Path(os.path.normpath(model_dir / str(metrics["dataset_from_model"]))))
    if metrics.get("dataset"):
        recorded = Path(str(metrics["dataset"]))
        tried.append(recorded if recorded.is_absolute() else Path.cwd() / recorded)
    for path in tried:
        if (path / MANIFEST_FILE).is_file():
            return path, tried
    return None, tried


def parity_session(
    model_dir: Path, metrics: dict[str, Any], model: Estimator, features: tuple[str, ...]
) -> tuple[str, np.ndarray]:
    """Raw inputs (T, F) for the parity check and what they are: a whole held-out (test,
    else β) session of the model's dataset; when the dataset is not found,
    ``SYNTHETIC_STEPS`` synthetic steps around the model's training input statistics."""
    dataset, tried = find_dataset(model_dir, metrics)
    if dataset is None:
        where = " or ".join(str(p) for p in tried) or "nowhere (metrics.json names none)"
        return (
            f"{SYNTHETIC_STEPS} synthetic steps (dataset not found at {where})",
            synthetic_inputs(model, features, SYNTHETIC_STEPS),
        )
    table, manifest = read_dataset(dataset)
    if tuple(manifest.features) != features:
        raise DeployError(
            f"{dataset}: has features {', '.join(manifest.features)}, the model takes "
            f"{', '.join(features)}: not the model's dataset"
        )
    for split in ("test", "beta"):
        sel = table[table["split"] == split]
        if len(sel):
            session = str(sel["session"].iloc[0])
            rows = sel[sel["session"] == session]
            label = f"{split} session {session} of {dataset}"
            if metrics.get("manifest_sha256") not in (None, manifest_hash(dataset)):
                label += " (rebuilt since training: its manifest differs)"
            return label, rows.loc[:, list(features)].to_numpy(np.float32)
    raise DeployError(f"{dataset}: no test or β session for the parity check")


def feature_units(features: tuple[str, ...], metrics: dict[str, Any]) -> dict[str, str]:
    """Each feature's unit: the dataset's (``metrics.json`` ``units``), else by name (models
    trained before named channels: ``pwm_*`` duty, ``skin_*`` ADC counts)."""
    saved = metrics.get("units")
    known: dict[str, Any] = saved if isinstance(saved, dict) else {}
    return {f: str(known.get(f) or default_unit(f)) for f in features}


def synthetic_inputs(model: Estimator, features: tuple[str, ...], steps: int) -> np.ndarray:
    """``steps`` rows of slowly varying inputs around the training inputs' mean and standard
    deviation (the model's normalisation): per input an AR(1) process
    :math:`a_t = 0.98\\,a_{t-1} + \\sqrt{1 - 0.98^2}\\,e_t` with unit variance, scaled,
    shifted and, for a recording's channels, clipped to their physical range (``pwm_*`` duty
    [0, 1], ``skin_*`` ADC counts [0, 1023])."""
    rng = np.random.default_rng(0)
    phi = 0.98
    e = rng.standard_normal((steps, len(features)))
    a = np.empty_like(e)
    a[0] = e[0]
    for t in range(1, steps):
        a[t] = phi * a[t - 1] + math.sqrt(1 - phi**2) * e[t]
    x = model.in_mean.numpy() + model.in_std.numpy() * a
    for i, f in enumerate(features):  # a duty and ADC counts have physical bounds
        if f.startswith(("pwm_", "skin_")):
            x[:, i] = np.clip(x[:, i], 0.0, 1.0 if f.startswith("pwm_") else 1023.0)
    return x.astype(np.float32)


def check_parity(model: Estimator, onnx_path: Path, inputs: np.ndarray) -> float:
    """Max |torch step − onnxruntime step| in rad over every tick of ``inputs`` and every
    output (an ensemble's estimate and σ̂ both); inf as soon as an output is not finite (NaN
    never matches, not even NaN)."""
    est = OnnxEstimator(onnx_path, warmup_steps=0)
    est.reset()
    h, c = model.initial_state(1)
    worst = 0.0
    with torch.no_grad():
        for row in inputs:
            x = torch.from_numpy(row)[None]
            y_onnx = np.asarray(est.step(row.tolist()), dtype=np.float64).reshape(-1)
            if isinstance(model, CurvatureEnsemble):
                y_t, s_t, (h, c) = model.step_spread(x, (h, c))
                # no sigma output: no match
                s_onnx = np.asarray(math.nan if est.sigma is None else est.sigma).reshape(-1)
                diff = max(_worst(y_t[0].numpy(), y_onnx), _worst(s_t[0].numpy(), s_onnx))
            else:
                y_t, (h, c) = model.step(x, (h, c))
                diff = _worst(y_t[0].numpy(), y_onnx)
            if not math.isfinite(diff):
                return math.inf
            worst = max(worst, diff)
    return worst


def _worst(a: np.ndarray, b: np.ndarray) -> float:
    """max |a − b| over outputs of equal count (inf if the counts differ or any is NaN)."""
    a = np.asarray(a, dtype=np.float64).reshape(-1)
    if a.shape != b.shape:
        return math.inf
    d = np.abs(a - b)
    return float(d.max()) if np.isfinite(d).all() else math.inf


def deploy(
    model_dir: str | Path,
    calibration: str | Path | Sequence[str | Path],
    out: str | Path,
    controller: ControllerConfig | None = None,
) -> DeployReport:
    """Export ``model_dir``'s best model, check it, and write the bundle folder ``out``.

    ``calibration``: one ``calibration.json`` for every segment, or (a model of n outputs) one
    per segment, base to tip (``calibrate-pwm``'s ``-seg1`` … ``-seg<n>`` files), bundled as
    ``calibration.json``, ``calibration-2.json`` … (:func:`calibration_file`).

    The bundle is written into a temporary folder beside ``out`` and renamed into place only
    when every check passed; a failed deploy leaves no bundle behind (and an earlier bundle at
    ``out`` as it was)."""
    model_dir, out = Path(model_dir), Path(out)
    model, config = load_model(model_dir)
    metrics = load_metrics(model_dir)
    cal_files = (
        [Path(calibration)]
        if isinstance(calibration, str | Path)
        else [Path(c) for c in calibration]
    )
    for c in cal_files:
        Calibration.load(c)  # a bad file fails here, before any work, named
    if len(cal_files) not in (1, model.n_outputs):
        raise DeployError(
            f"--calibration: {len(cal_files)} files for a model of {model.n_outputs} "
            "segments: give one for every segment, or one per segment base to tip"
        )
    features = tuple(config["features"])
    rate = metrics.get("rate_hz")
    if isinstance(rate, bool) or not isinstance(rate, int | float) or not 1 <= rate <= 1000:
        raise DeployError(f"{model_dir / 'metrics.json'}: rate_hz {rate!r} is not a tick rate")
    rate = float(rate)
    if out.exists() and not _is_bundle(out):
        raise DeployError(f"{out}: exists and is not a bundle; choose another --out")
    h0, c0 = model.initial_state(1)
    test_rmse = metrics.get("test_rmse_deg")
    scores = {
        k: metrics[k] for k in ("alpha_rmse_deg", "beta_rmse_deg", "test_rmse_deg") if k in metrics
    }
    meta = {
        "features": ",".join(features),
        "units": json.dumps({**feature_units(features, metrics), "y": "rad"}),
        "target": str(metrics.get("target", TARGET)),
        "rate_hz": repr(rate),
        "hidden_size": str(model.hidden),
        "members": str(getattr(model, "size", 1)),
        "outputs": str(model.n_outputs),
        "initial_h": json.dumps([float(v) for v in h0[0]]),
        "initial_c": json.dumps([float(v) for v in c0[0]]),
        "dataset": str(metrics.get("dataset_name", "")),
        "dataset_manifest_sha256": str(metrics.get("manifest_sha256", "")),
        "metrics": json.dumps(json_safe(scores)),
        "producer": f"skinlearn {__version__}",
    }
    label, inputs = parity_session(model_dir, metrics, model, features)
    out.parent.mkdir(parents=True, exist_ok=True)
    partial = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".partial", dir=out.parent))
    try:
        onnx_path = partial / MODEL_FILE
        export_onnx(model, onnx_path, meta)
        worst = check_parity(model, onnx_path, inputs)
        if not worst <= PARITY_TOLERANCE_RAD:
            raise DeployError(
                f"{model_dir}: the ONNX model differs from the torch model by {worst:.2e} rad "
                f"on {label} (tolerance {PARITY_TOLERANCE_RAD:g}); no bundle written"
            )
        for i, c in enumerate(cal_files, start=1):
            shutil.copyfile(c, partial / calibration_file(i))
        ctl = replace(controller or ControllerConfig(), rate_hz=rate)
        (partial / CONTROLLER_FILE).write_text(
            f"# Controller settings for {model_dir.name}; see docs/control.md.\n" + dumps_toml(ctl)
        )
        _move_into_place(partial, out)
    except BaseException:
        shutil.rmtree(partial, ignore_errors=True)
        raise
    return DeployReport(
        out,
        worst,
        len(inputs),
        label,
        float(test_rmse) if isinstance(test_rmse, int | float) else None,
        model.hidden,
        features,
        rate,
        getattr(model, "size", 1),
        model.n_outputs,
        tuple(calibration_file(i) for i in range(1, len(cal_files) + 1)),
    )


BUNDLE_FILES = (MODEL_FILE, calibration_file(1), CONTROLLER_FILE)


def _is_bundle(folder: Path) -> bool:
    """An earlier bundle (or an empty folder) that a new deploy may replace."""
    return folder.is_dir() and all(
        p.name in BUNDLE_FILES or re.fullmatch(r"calibration-[1-9][0-9]*\.json", p.name)
        for p in folder.iterdir()
    )


def _move_into_place(partial: Path, out: Path) -> None:
    """Rename the finished bundle to ``out``, replacing an earlier bundle there."""
    if not out.exists():
        partial.rename(out)
        return
    old = partial.with_suffix(".old")
    out.rename(old)
    partial.rename(out)
    shutil.rmtree(old, ignore_errors=True)
