"""The estimator: normalise → dropout → one LSTM layer → fully connected → curvature (rad).

The paper's network (sources §1) with the input normalisation inside the model, so that a saved
model maps raw inputs (PWM duty, ADC counts) to radians on its own. The LSTM is torch's
(gate order i, f, g, o):

.. math::

    z_t = (x_t - \\mu) / \\sigma, \\qquad
    [i, f, g, o] = W_{ih} z_t + b_{ih} + W_{hh} h_{t-1} + b_{hh},

    c_t = \\sigma(f) \\odot c_{t-1} + \\sigma(i) \\odot \\tanh(g), \\qquad
    h_t = \\sigma(o) \\odot \\tanh(c_t),

    \\hat q_t = \\bar q + s_q (w^\\top h_t + b + [v^\\top z_t]).

With ``n_outputs`` = n > 1 (one curvature per segment of an n-segment robot) the head is
n × H (and the linear path n × F): :math:`\\hat q_t \\in \\mathbb R^n`, each output with its
own :math:`\\bar q_i, s_{q,i}`; the outputs are (…, T, n) instead of (…, T).

The bracketed term is the optional *linear path* (``linear_path``): a linear map of the
normalised inputs added to the head, so that the static, near-linear part of the sensor →
curvature relation extrapolates linearly and the LSTM only carries the history on top of it.

:meth:`CurvatureLSTM.step` writes these equations out for one tick with the state carried by
the caller — the way the deployed estimator runs — and must agree with the batched
full-sequence :meth:`CurvatureLSTM.forward` (tested).
"""

from __future__ import annotations

from typing import cast

import torch
from torch import nn

from skinlearn.train.data import Normalisation

State = tuple[torch.Tensor, torch.Tensor]


class CurvatureLSTM(nn.Module):
    """Raw inputs (…, T, F) → curvature in rad (…, T), or (…, T, n) for ``n_outputs`` = n > 1.
    Dropout is active only in train()."""

    in_mean: torch.Tensor
    in_std: torch.Tensor
    out_mean: torch.Tensor
    out_std: torch.Tensor

    def __init__(
        self,
        n_inputs: int,
        hidden: int,
        dropout: float = 0.1,
        linear_path: bool = False,
        n_outputs: int = 1,
    ) -> None:
        super().__init__()
        if n_outputs < 1:
            raise ValueError(f"n_outputs must be >= 1, got {n_outputs}")
        self.n_inputs, self.hidden, self.n_outputs = n_inputs, hidden, n_outputs
        out_shape = () if n_outputs == 1 else (n_outputs,)
        self.register_buffer("in_mean", torch.zeros(n_inputs))
        self.register_buffer("in_std", torch.ones(n_inputs))
        self.register_buffer("out_mean", torch.zeros(out_shape))
        self.register_buffer("out_std", torch.ones(out_shape))
        self.dropout = nn.Dropout(dropout)
        self.lstm = nn.LSTM(n_inputs, hidden, batch_first=True)
        self.head = nn.Linear(hidden, n_outputs)
        self.linear = nn.Linear(n_inputs, n_outputs, bias=False) if linear_path else None
        # the state a sequence starts from: zero (MATLAB) unless training learns it
        self.h0 = nn.Parameter(torch.zeros(hidden), requires_grad=False)
        self.c0 = nn.Parameter(torch.zeros(hidden), requires_grad=False)

    def set_normalisation(self, norm: Normalisation) -> None:
        self.in_mean.copy_(torch.tensor(norm.mean))
        self.in_std.copy_(torch.tensor(norm.std))
        if norm.outputs != self.n_outputs:
            raise ValueError(
                f"normalisation for {norm.outputs} outputs, model has {self.n_outputs}"
            )
        self.out_mean.copy_(torch.tensor(norm.target_mean))
        self.out_std.copy_(torch.tensor(norm.target_std))

    def forward_z(self, x: torch.Tensor, state: State | None = None) -> tuple[torch.Tensor, State]:
        """Raw inputs (B, T, F) → normalised outputs (B, T) (n outputs: (B, T, n)) and the
        final (h, c)."""
        z = self.dropout((x - self.in_mean) / self.in_std)
        if state is None:
            h0, c0 = self.initial_state(x.shape[0])
            state = (h0[None], c0[None])
        out, (h, c) = self.lstm(z, state)
        return self.readout(out, z), (h, c)

    def readout(self, h: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """Normalised output (…) — (…, n) for n outputs — from the hidden state (…, H) and
        the normalised inputs (…, F)."""
        y = self.head(h)
        if self.linear is not None:
            y = y + self.linear(z)
        return y.squeeze(-1)

    def forward(self, x: torch.Tensor, state: State | None = None) -> tuple[torch.Tensor, State]:
        """Raw inputs (B, T, F) → curvature (B, T) in rad ((B, T, n) for n outputs) and the
        final (h, c)."""
        y, state = self.forward_z(x, state)
        return self.out_mean + self.out_std * y, state

    def initial_state(self, batch: int = 1) -> State:
        """The (h, c) a sequence starts from, each (B, H): zero unless learned."""
        return self.h0.expand(batch, -1), self.c0.expand(batch, -1)

    @torch.no_grad()
    def step(self, x: torch.Tensor, state: State) -> tuple[torch.Tensor, State]:
        """One tick, deployment style: raw inputs (B, F) and (h, c) each (B, H) → curvature
        (B,) in rad ((B, n) for n outputs) and the new (h, c). Inference only (no dropout)."""
        h, c = state
        z = (x - self.in_mean) / self.in_std
        w_ih, w_hh, b_ih, b_hh = self.lstm.all_weights[0]
        gates = z @ w_ih.T + b_ih + h @ w_hh.T + b_hh
        i, f, g, o = gates.chunk(4, dim=-1)
        c = torch.sigmoid(f) * c + torch.sigmoid(i) * torch.tanh(g)
        h = torch.sigmoid(o) * torch.tanh(c)
        y = self.readout(h, z)
        return self.out_mean + self.out_std * y, (h, c)


class CurvatureEnsemble(nn.Module):
    """K :class:`CurvatureLSTM` members of one shape and one normalisation (trained from K
    seeds), run side by side: the estimate is their mean and σ̂ their calibrated spread,

    .. math::

        \\hat q_t = \\frac1K \\sum_k \\hat q^{(k)}_t, \\qquad
        \\hat\\sigma_t = s \\, \\sqrt{\\frac{1}{K-1} \\sum_k (\\hat q^{(k)}_t - \\hat q_t)^2}

    in rad, with the scale ``s`` (``sigma_scale``) fitted on α so that 95 % of the α errors
    lie within ±2σ̂ (:func:`calibrate_sigma`; 1 until then). The state is the members' (h, c)
    side by side, each (…, B, K·H): member k owns units k·H … (k+1)·H − 1, so a caller carries
    one pair of tensors as it does for a single model.
    """

    sigma_scale: torch.Tensor

    def __init__(self, members: list[CurvatureLSTM]) -> None:
        super().__init__()
        if len(members) < 2:
            raise ValueError(f"an ensemble needs at least 2 members, got {len(members)}")
        first = members[0]

        def shape(m: CurvatureLSTM) -> tuple[object, ...]:
            return m.n_inputs, m.hidden, m.linear is None, m.n_outputs

        for m in members[1:]:
            if shape(m) != shape(first):
                raise ValueError(
                    "ensemble members must share n_inputs, hidden, linear_path and n_outputs"
                )
            for name in ("in_mean", "in_std", "out_mean", "out_std"):
                if not torch.equal(getattr(m, name), getattr(first, name)):
                    raise ValueError(f"ensemble members must share their normalisation ({name})")
        self.members = nn.ModuleList(members)
        self.n_inputs, self.member_hidden, self.size = first.n_inputs, first.hidden, len(members)
        self.n_outputs = first.n_outputs
        self.hidden = self.size * self.member_hidden  # the width of the carried state
        self.register_buffer("sigma_scale", torch.ones(()))

    @property
    def lstms(self) -> list[CurvatureLSTM]:
        return cast(list[CurvatureLSTM], list(self.members))

    @property
    def in_mean(self) -> torch.Tensor:  # the members' shared normalisation, raw units
        return self.lstms[0].in_mean

    @property
    def in_std(self) -> torch.Tensor:
        return self.lstms[0].in_std

    def initial_state(self, batch: int = 1) -> State:
        """The members' initial states side by side, each (B, K·H)."""
        return _side_by_side([m.initial_state(batch) for m in self.lstms])

    def _members(self, state: State) -> list[State]:
        """Each member's part of a side-by-side ``state``."""
        h, c = state
        split = self.member_hidden
        return list(zip(h.split(split, dim=-1), c.split(split, dim=-1), strict=True))

    def forward_members(
        self, x: torch.Tensor, state: State | None = None
    ) -> tuple[torch.Tensor, State]:
        """Raw inputs (B, T, F) → every member's curvature (B, T, K) in rad and the final
        state (each (1, B, K·H))."""
        parts = self._members(state) if state is not None else [None] * self.size
        runs = [m(x, s) for m, s in zip(self.lstms, parts, strict=True)]
        return torch.stack([y for y, _ in runs], -1), _side_by_side([s for _, s in runs])

    def spread(self, ys: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Members' outputs (…, K) → (mean, σ̂) in rad."""
        return ys.mean(-1), self.sigma_scale * ys.std(-1, correction=1)

    def forward(self, x: torch.Tensor, state: State | None = None) -> tuple[torch.Tensor, State]:
        """Raw inputs (B, T, F) → the mean curvature (B, T) in rad and the final state."""
        ys, state = self.forward_members(x, state)
        return ys.mean(-1), state

    @torch.no_grad()
    def step_spread(
        self, x: torch.Tensor, state: State
    ) -> tuple[torch.Tensor, torch.Tensor, State]:
        """One tick: raw inputs (B, F), state each (B, K·H) → mean (B,), σ̂ (B,) in rad and
        the new state. Inference only."""
        runs = [m.step(x, s) for m, s in zip(self.lstms, self._members(state), strict=True)]
        mean, sigma = self.spread(torch.stack([y for y, _ in runs], -1))
        return mean, sigma, _side_by_side([s for _, s in runs])

    @torch.no_grad()
    def step(self, x: torch.Tensor, state: State) -> tuple[torch.Tensor, State]:
        """One tick as :meth:`CurvatureLSTM.step`: the mean curvature (B,) and the new state."""
        mean, _, state = self.step_spread(x, state)
        return mean, state


def _side_by_side(states: list[State]) -> State:
    """The members' (h, c) concatenated along the hidden units."""
    return torch.cat([h for h, _ in states], -1), torch.cat([c for _, c in states], -1)


Estimator = CurvatureLSTM | CurvatureEnsemble

#: the share of α errors :func:`calibrate_sigma` puts within ±2σ̂
SIGMA_COVERAGE = 0.95


def calibrate_sigma(err_rad: torch.Tensor, raw_spread_rad: torch.Tensor) -> float:
    """The scale s for which a share ``SIGMA_COVERAGE`` of the errors lies within ±2·s·spread:
    the ``SIGMA_COVERAGE`` quantile of |e| / (2·spread) over rows with a positive spread."""
    ok = raw_spread_rad > 0
    if not bool(ok.any()):
        raise ValueError("the ensemble's members agree exactly on every row: no spread")
    ratio = err_rad[ok].abs() / (2 * raw_spread_rad[ok])
    return float(torch.quantile(ratio.double(), SIGMA_COVERAGE))
