"""The estimator: normalise → dropout → one LSTM layer → fully connected → curvature (rad).

The paper's network (sources §1) with the input normalisation inside the model, so that a saved
model maps raw inputs (PWM duty, ADC counts) to radians on its own. The LSTM is torch's
(gate order i, f, g, o):

.. math::

    z_t = (x_t - \\mu) / \\sigma, \\qquad
    [i, f, g, o] = W_{ih} z_t + b_{ih} + W_{hh} h_{t-1} + b_{hh},

    c_t = \\sigma(f) \\odot c_{t-1} + \\sigma(i) \\odot \\tanh(g), \\qquad
    h_t = \\sigma(o) \\odot \\tanh(c_t),

    \\hat q_t = \\bar q + s_q (w^\\top h_t + b).

:meth:`CurvatureLSTM.step` writes these equations out for one tick with the state carried by
the caller — the way the deployed estimator runs — and must agree with the batched
full-sequence :meth:`CurvatureLSTM.forward` (tested).
"""

from __future__ import annotations

import torch
from torch import nn

from skinlearn.train.data import Normalisation

State = tuple[torch.Tensor, torch.Tensor]


class CurvatureLSTM(nn.Module):
    """Raw inputs (…, T, F) → curvature in rad (…, T). Dropout is active only in train()."""

    in_mean: torch.Tensor
    in_std: torch.Tensor
    out_mean: torch.Tensor
    out_std: torch.Tensor

    def __init__(self, n_inputs: int, hidden: int, dropout: float = 0.1) -> None:
        super().__init__()
        self.n_inputs, self.hidden = n_inputs, hidden
        self.register_buffer("in_mean", torch.zeros(n_inputs))
        self.register_buffer("in_std", torch.ones(n_inputs))
        self.register_buffer("out_mean", torch.zeros(()))
        self.register_buffer("out_std", torch.ones(()))
        self.dropout = nn.Dropout(dropout)
        self.lstm = nn.LSTM(n_inputs, hidden, batch_first=True)
        self.head = nn.Linear(hidden, 1)
        # the state a sequence starts from: zero (MATLAB) unless training learns it
        self.h0 = nn.Parameter(torch.zeros(hidden), requires_grad=False)
        self.c0 = nn.Parameter(torch.zeros(hidden), requires_grad=False)

    def set_normalisation(self, norm: Normalisation) -> None:
        self.in_mean.copy_(torch.tensor(norm.mean))
        self.in_std.copy_(torch.tensor(norm.std))
        self.out_mean.fill_(norm.target_mean)
        self.out_std.fill_(norm.target_std)

    def forward_z(self, x: torch.Tensor, state: State | None = None) -> tuple[torch.Tensor, State]:
        """Raw inputs (B, T, F) → normalised outputs (B, T) and the final (h, c)."""
        z = self.dropout((x - self.in_mean) / self.in_std)
        if state is None:
            h0, c0 = self.initial_state(x.shape[0])
            state = (h0[None], c0[None])
        out, (h, c) = self.lstm(z, state)
        return self.head(out).squeeze(-1), (h, c)

    def forward(self, x: torch.Tensor, state: State | None = None) -> tuple[torch.Tensor, State]:
        """Raw inputs (B, T, F) → curvature (B, T) in rad and the final (h, c)."""
        y, state = self.forward_z(x, state)
        return self.out_mean + self.out_std * y, state

    def initial_state(self, batch: int = 1) -> State:
        """The (h, c) a sequence starts from, each (B, H): zero unless learned."""
        return self.h0.expand(batch, -1), self.c0.expand(batch, -1)

    @torch.no_grad()
    def step(self, x: torch.Tensor, state: State) -> tuple[torch.Tensor, State]:
        """One tick, deployment style: raw inputs (B, F) and (h, c) each (B, H) → curvature
        (B,) in rad and the new (h, c). Inference only (no dropout)."""
        h, c = state
        z = (x - self.in_mean) / self.in_std
        w_ih, w_hh, b_ih, b_hh = self.lstm.all_weights[0]
        gates = z @ w_ih.T + b_ih + h @ w_hh.T + b_hh
        i, f, g, o = gates.chunk(4, dim=-1)
        c = torch.sigmoid(f) * c + torch.sigmoid(i) * torch.tanh(g)
        h = torch.sigmoid(o) * torch.tanh(c)
        y = self.head(h).squeeze(-1)
        return self.out_mean + self.out_std * y, (h, c)
