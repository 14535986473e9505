"""Helpers shared by the controller tests (this module holds no tests of its own).

- :func:`export_lstm`: a real single-step ONNX estimator, nn.LSTM(F, H) + Linear exported by
  torch in eval mode to the bundle's I/O contract (tests may import torch; the runner may not);
- :func:`make_bundle`: a bundle folder with that model, the twin's calibration and a
  controller.toml;
- :class:`FakeRig`: a rig with no physics that emits one skin frame per call (or stops), and
  records every PWM command — for the fault and clamp tests;
- :class:`ScriptedEstimator`: returns values from a script (NaN, huge, anything).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from stand_ins import twin_calibration

from skinlearn.control.config import ControllerConfig
from skinlearn.frames import MocapFrame, SkinFrame
from skinlearn.rig.base import Rig, RigInfo


def export_lstm(
    path: Path,
    features: Sequence[str] = ("pwm_a", "skin_a"),
    hidden: int = 8,
    rate_hz: float = 85.0,
    seed: int = 0,
    scale: float = 0.1,
    nan_output: bool = False,
) -> Any:
    """Export a random LSTM estimator (normalisation inside: x/1000) with the contract's I/O;
    return the torch module (eval mode) for comparisons."""
    import onnx
    import torch
    from torch import nn

    torch.manual_seed(seed)

    class Step(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.lstm = nn.LSTM(len(features), hidden, batch_first=True)
            self.fc = nn.Linear(hidden, 1)
            with torch.no_grad():
                self.fc.weight.mul_(scale)
                self.fc.bias.fill_(math.nan if nan_output else 0.0)

        def forward(
            self, x: torch.Tensor, h: torch.Tensor, c: torch.Tensor
        ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
            z, (h2, c2) = self.lstm((x / 1000.0).unsqueeze(1), (h, c))
            return self.fc(z[:, 0, :]), h2, c2

    model = Step().eval()
    f = len(features)
    with warnings.catch_warnings():  # the TorchScript exporter's deprecation notices
        warnings.simplefilter("ignore")
        torch.onnx.export(
            model,
            (torch.zeros(1, f), torch.zeros(1, 1, hidden), torch.zeros(1, 1, hidden)),
            str(path),
            input_names=["x", "h", "c"],
            output_names=["y", "h_out", "c_out"],
            dynamo=False,
        )
    m = onnx.load(str(path))
    meta = {"features": ",".join(features), "rate_hz": str(rate_hz), "hidden_size": str(hidden)}
    for k, v in meta.items():
        p = m.metadata_props.add()
        p.key, p.value = k, v
    onnx.save(m, str(path))
    return model


def make_bundle(
    folder: Path,
    features: Sequence[str] = ("pwm_a", "skin_a"),
    rate_hz: float = 85.0,
    cfg: ControllerConfig | None = None,
) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    export_lstm(folder / "model.onnx", features, rate_hz=rate_hz)
    twin_calibration().save(folder / "calibration.json")
    (cfg or ControllerConfig()).save(folder / "controller.toml")
    return folder


class FakeRig(Rig):
    """A rig without physics on a virtual clock.

    Each ``wait_until`` emits the skin frames due at 250 Hz up to then (none once
    ``skin_stops_ns`` has passed); mocap reports ``mocap_q`` (None: no mocap). Every
    ``set_pwm`` is recorded as (time, duties) after the rig's own clamp.
    """

    def __init__(
        self,
        max_duty: float = 1.0,
        skin_stops_ns: int | None = None,
        truth_q: float = 0.0,
    ) -> None:
        self.info = RigInfo(
            kind="sim",
            compartments=("A", "B"),
            skin_channels=("A", "B"),
            base_body="base",
            tip_body="tip",
            normal_in_base=(0.0, 0.0, 1.0),
            skin_rate_hz=250.0,
            mocap_rate_hz=0.0,
            max_duty=max_duty,
        )
        self.t = 0
        self.skin_stops_ns = skin_stops_ns
        self._next_skin = 0
        self._seq = 0
        self._skin: list[SkinFrame] = []
        self.commands: list[tuple[int, tuple[float, ...]]] = []
        self.closed = False
        self.truth_q = truth_q

    def connect(self) -> None:
        self.vent()

    def close(self) -> None:
        self.vent()
        self.closed = True

    def now_ns(self) -> int:
        return self.t

    def wait_until(self, t_ns: int) -> None:
        self.t = max(self.t, t_ns)
        while self._next_skin <= self.t:
            if self.skin_stops_ns is None or self._next_skin < self.skin_stops_ns:
                self._skin.append(
                    SkinFrame(self._seq, self._next_skin // 1000, (500, 500), self._next_skin)
                )
                self._seq = (self._seq + 1) & 0xFFFF
            self._next_skin += 4_000_000

    realtime = False

    def _send_pwm(self, duty: tuple[float, ...]) -> tuple[float, ...]:
        self.commands.append((self.t, duty))
        return duty

    def _read_skin(self) -> list[SkinFrame]:
        out, self._skin = self._skin, []
        return out

    def _read_mocap(self) -> list[MocapFrame]:
        return []

    def ground_truth(self) -> dict[str, float | list[float]]:
        return {
            "curvature_rad": self.truth_q,
            "rate_rad_s": 0.0,
            "pressure_kpa": [0.0, 0.0],
            "torque_nm": 0.0,
            "curvatures_rad": [self.truth_q],
            "rates_rad_s": [0.0],
            "torques_nm": [0.0],
        }


class ScriptedEstimator:
    """Returns ``script(step)`` at each step; records the features it was given."""

    def __init__(
        self, script: Callable[[int], float], features: Sequence[str] = ("pwm_a", "skin_a")
    ) -> None:
        self.script = script
        self.features = tuple(features)
        self.inputs: list[list[float]] = []

    def reset(self) -> None:
        self.inputs.clear()

    def step(self, x: Sequence[float]) -> float:
        self.inputs.append(list(x))
        return self.script(len(self.inputs) - 1)
