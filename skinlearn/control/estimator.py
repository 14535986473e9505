"""The curvature estimator at run time: one ONNX step per tick, through onnxruntime.

The model (``model.onnx`` of a bundle) is a single-step stateful LSTM (sources §10):

- inputs ``x`` float32 [1, F] — raw features in the order of the metadata key ``features``
  (any number: a recording's ``pwm_<compartment>`` duties in [0, 1] and ``skin_<skin>`` raw ADC
  counts, e.g. ``pwm_a,skin_a,skin_b,skin_c,skin_d``, or an imported dataset's channels; each
  one's unit in the metadata key ``units``; normalisation is inside the graph), ``h`` and
  ``c`` float32 [1, 1, H];
- outputs ``y`` float32 [1, n] — the curvature in rad, n = 1, or one per segment for a model
  with n outputs (metadata ``outputs``) — and ``h_out``, ``c_out``; a seed ensemble's model
  also ``sigma`` float32 [1, n] — σ̂, the members' calibrated spread in rad (kept in
  :attr:`OnnxEstimator.sigma`; None for a single model);
- metadata ``features``, ``rate_hz``, ``hidden_size`` (the state's width); optionally
  ``units`` (JSON: feature → unit), ``members`` (K), ``outputs`` (n, 1 if absent),
  ``initial_h`` and ``initial_c`` (JSON lists: the state a session starts from; zero if
  absent).

:meth:`OnnxEstimator.step` returns a float for one output and a tuple of n floats for n (σ̂
likewise), which the runner takes as one curvature per segment: ONE onnxruntime call a tick
for every segment.

onnxruntime is stateless, so :class:`OnnxEstimator` carries ``h`` and ``c`` from step to step.
The session runs on one thread, sequentially, without spinning, and is warmed up before use
(sources §10: ~19 µs a step at H = 30). A non-finite output is returned as it is and flagged
(``last_finite``), and the state is not advanced with it; ``strict=True`` raises
:class:`NonFiniteEstimate` instead.

No torch here: this module runs on a lab PC with numpy and onnxruntime only.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from itertools import pairwise
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from skinlearn.config import ConfigError


class EstimatorError(ConfigError):
    """The model file is missing, unreadable, or does not follow the I/O contract."""


class NonFiniteEstimate(ArithmeticError):
    """The estimator returned NaN or infinity."""


class Estimator(Protocol):
    """What the runner needs from an estimator."""

    features: tuple[str, ...]

    def step(self, x: Sequence[float]) -> float | Sequence[float]:
        """One tick: the curvature estimate (rad) for raw features ``x``: one float for one
        segment, or one per segment."""
        ...

    def reset(self) -> None:
        """Zero the recurrent state."""
        ...


class MocapFeedback:
    """Motion capture as the estimate: the newest valid curvature of every segment from the
    ring bodies (held while tracking is lost; NaN before the first valid frame, which the
    runner's safety check refuses). Takes no features.

    The runner calls :meth:`observe` with each mocap frame's per-segment curvatures before it
    calls :meth:`step`. Closing the loop on motion capture is the baseline a skin estimator is
    compared with, and the way to run the controller before a model exists."""

    features: tuple[str, ...] = ()

    def __init__(self, segments: int) -> None:
        self.value: tuple[float, ...] = (math.nan,) * segments

    def observe(self, q: Sequence[float], valid: bool) -> None:
        if valid:
            self.value = tuple(q)

    def step(self, x: Sequence[float]) -> tuple[float, ...]:
        return self.value

    def reset(self) -> None:
        self.value = (math.nan,) * len(self.value)


class PerSegment:
    """One single-segment estimator per segment, side by side: segment i's model reads its
    own compartments and skins (its feature names with the segment number appended:
    ``pwm_a`` → ``pwm_a2``) and gives that segment's curvature. The baseline beside one
    model with n outputs."""

    def __init__(self, models: Sequence[Any]) -> None:
        self.models = list(models)
        self.features = tuple(
            f"{name}{i + 1}" for i, m in enumerate(self.models) for name in m.features
        )
        ends = np.cumsum([len(m.features) for m in self.models]).tolist()
        self._slices = [slice(a, b) for a, b in pairwise([0, *ends])]

    def step(self, x: Sequence[float]) -> tuple[float, ...]:
        return tuple(float(m.step(x[s])) for m, s in zip(self.models, self._slices, strict=True))

    def reset(self) -> None:
        for m in self.models:
            m.reset()

    def prewarm(self) -> None:
        for m in self.models:
            prewarm(m)


def prewarm(estimator: object) -> None:
    """Call ``estimator.prewarm()`` where it has one (it must not change its state)."""
    fn = getattr(estimator, "prewarm", None)
    if fn is not None:
        fn()


def session_options() -> Any:
    """onnxruntime options for the lowest single-step latency (sources §10)."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    opts.inter_op_num_threads = 1
    opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
    opts.add_session_config_entry("session.inter_op.allow_spinning", "0")
    return opts


class OnnxEstimator:
    """The bundle's ONNX model as a stateful one-step estimator.

    Attributes:
        features: feature names in input order; units: each one's unit (from the metadata,
        "?" where absent); rate_hz: the rate it was trained at; hidden_size: the state's width
        (H, or K·H for an ensemble); metadata: every metadata_props entry; last_finite:
        whether the last output was finite; sigma: the last step's σ̂ in rad, a tuple for n
        outputs (None: the model has no ``sigma`` output); outputs: n.
    """

    def __init__(self, path: str | Path, warmup_steps: int = 200, strict: bool = False) -> None:
        import onnxruntime as ort

        self.path = path = Path(path)
        if not path.is_file():
            raise EstimatorError(f"{path}: no such file")
        try:
            self._session = ort.InferenceSession(
                str(path),
                sess_options=session_options(),
                providers=["CPUExecutionProvider"],
            )
        except Exception as e:  # onnxruntime raises its own Fail/InvalidGraph types
            raise EstimatorError(f"{path}: not a loadable ONNX model ({e})") from e
        self.metadata = meta = dict(self._session.get_modelmeta().custom_metadata_map)
        for key in ("features", "rate_hz", "hidden_size"):
            if key not in meta:
                raise EstimatorError(f"{path}: metadata_props lack {key!r} (found: {sorted(meta)})")
        self.features = tuple(f.strip() for f in meta["features"].split(",") if f.strip())
        try:
            units = json.loads(meta.get("units", "{}"))
        except json.JSONDecodeError as e:
            raise EstimatorError(f"{path}: bad units metadata ({e})") from e
        self.units = (
            {f: str(units.get(f, "?")) for f in self.features} if isinstance(units, dict) else {}
        )
        try:
            self.rate_hz = float(meta["rate_hz"])
            self.hidden_size = int(meta["hidden_size"])
            self.outputs = int(meta.get("outputs", "1"))
        except ValueError as e:
            raise EstimatorError(
                f"{path}: bad rate_hz, hidden_size or outputs metadata ({e})"
            ) from e
        if not 1 <= self.outputs <= 8:
            raise EstimatorError(f"{path}: outputs {self.outputs} not in [1, 8]")
        self._check_io()
        self._h0, self._c0 = self._initial("initial_h"), self._initial("initial_c")
        self.has_sigma = "sigma" in {o.name for o in self._session.get_outputs()}
        self._nan = math.nan if self.outputs == 1 else (math.nan,) * self.outputs
        self.sigma: float | tuple[float, ...] | None = self._nan if self.has_sigma else None
        self._bind()
        self.strict = False  # the warm-up only exercises the session; its outputs are unused
        self.last_finite = True
        self.steps = 0
        for _ in range(warmup_steps):
            self.step([0.0] * len(self.features))
        self.reset()
        self.steps = 0
        self.strict = strict

    def _check_io(self) -> None:
        s, path = self._session, self.path
        inputs = {i.name: i for i in s.get_inputs()}
        outputs = {o.name: o for o in s.get_outputs()}
        want_in = {"x": [1, len(self.features)], "h": [1, 1, self.hidden_size]}
        want_in["c"] = want_in["h"]
        for name, shape in want_in.items():
            if name not in inputs:
                raise EstimatorError(f"{path}: no input {name!r} (inputs: {sorted(inputs)})")
            got = inputs[name].shape
            if len(got) != len(shape) or any(
                isinstance(g, int) and g != w for g, w in zip(got, shape, strict=True)
            ):
                raise EstimatorError(f"{path}: input {name!r} has shape {got}, expected {shape}")
            if inputs[name].type != "tensor(float)":
                raise EstimatorError(f"{path}: input {name!r} is {inputs[name].type}, not float32")
        for name in ("y", "h_out", "c_out"):
            if name not in outputs:
                raise EstimatorError(f"{path}: no output {name!r} (outputs: {sorted(outputs)})")
        width = outputs["y"].shape[-1] if outputs["y"].shape else None
        if isinstance(width, int) and width != self.outputs:
            raise EstimatorError(
                f"{path}: output 'y' has {width} values, the metadata says outputs {self.outputs}"
            )

    def prewarm(self) -> None:
        """Run the model on the last input and state and discard the result.

        The first run after the process has slept is slow on a busy machine (its code and data
        are out of the caches: ~0.35 ms instead of ~0.02 ms measured here); the runner calls
        this shortly before each tick so that the tick's own step is fast. The outputs land in
        the buffers the next step overwrites; the state it reads is untouched."""
        self._session.run_with_iobinding(self._binding[self._side])

    def _bind(self) -> None:
        """Bind every input and output to a preallocated array, twice (I/O binding: no
        per-step allocation or argument checking in Python; sources §10). Binding ``i`` reads
        the state pair ``i`` and writes pair ``1 − i``; a step runs ``_binding[_side]`` and
        flips ``_side`` when its output is finite, so the new state becomes the next input."""
        zeros = np.zeros
        self._x = zeros((1, len(self.features)), dtype=np.float32)
        self._y = zeros((1, self.outputs), dtype=np.float32)
        self._sigma_out = zeros((1, self.outputs), dtype=np.float32)
        self._state = [(self._h0.copy(), self._c0.copy()), (self._h0.copy(), self._c0.copy())]
        self._binding = []
        for side in (0, 1):
            b = self._session.io_binding()
            (h_in, c_in), (h_out, c_out) = self._state[side], self._state[1 - side]
            outputs = [("y", self._y), ("h_out", h_out), ("c_out", c_out)]
            if self.has_sigma:
                outputs.append(("sigma", self._sigma_out))
            for name, arr in [("x", self._x), ("h", h_in), ("c", c_in)]:
                b.bind_cpu_input(name, arr)
            for name, arr in outputs:
                b.bind_output(name, "cpu", 0, np.float32, list(arr.shape), arr.ctypes.data)
            self._binding.append(b)
        self._side = 0

    def _initial(self, key: str) -> np.ndarray:
        """The state a session starts from: metadata ``key`` (a JSON list), else zeros."""
        shape = (1, 1, self.hidden_size)
        if key not in self.metadata:
            return np.zeros(shape, dtype=np.float32)
        try:
            return np.asarray(json.loads(self.metadata[key]), dtype=np.float32).reshape(shape)
        except (ValueError, TypeError) as e:
            raise EstimatorError(f"{self.path}: bad {key} metadata ({e})") from e

    def reset(self) -> None:
        """Back to the model's initial state (``initial_h``/``initial_c``, zero if absent)."""
        h, c = self._state[self._side]
        h[...] = self._h0
        c[...] = self._c0
        self.last_finite = True
        if self.has_sigma:
            self.sigma = self._nan

    def step(self, x: Sequence[float]) -> float | tuple[float, ...]:
        """One tick: the curvature (rad), a float for one output, a tuple for n."""
        self._x[0, :] = x
        self._session.run_with_iobinding(self._binding[self._side])
        self.steps += 1
        if self.outputs == 1:
            one = float(self._y[0, 0])
            if self.has_sigma:
                self.sigma = float(self._sigma_out[0, 0])
            value: float | tuple[float, ...] = one
            finite = math.isfinite(one)
        else:
            value = tuple(self._y[0].tolist())
            if self.has_sigma:
                self.sigma = tuple(self._sigma_out[0].tolist())
            finite = all(map(math.isfinite, value))
        if finite:
            self._side ^= 1  # the state just written is the next step's input
            self.last_finite = True
        else:
            self.last_finite = False
            if self.strict:
                raise NonFiniteEstimate(f"{self.path}: estimate {value} at step {self.steps}")
        return value
