"""One time step of a stacked ``nn.LSTM``, written out for the control loop's small batches.

``nn.LSTM``'s oneDNN path pays a fixed ~60 us per layer and call, which dominates a single step
at batch 1 (F at 100 Hz) or 28 (G per decision); these few ops take about half that time.
"""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["lstm_step"]


def lstm_step(
    lstm: nn.LSTM, x: torch.Tensor, h: torch.Tensor, c: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """One step of ``lstm`` (input (N, in), state (layers, N, hidden), nn.LSTM's layout).

    Same equations and weights as ``nn.LSTM`` (gates i, f, g, o; a test checks both agree). It
    is an inference path: dropout between layers, which ``nn.LSTM`` applies while training, is
    never applied. One sigmoid over all four gates (g's is unused) costs less than four calls.

    Returns:
        The top layer's output (N, hidden) and the new state (h, c), each (layers, N, hidden).

    Example:
        >>> lstm = nn.LSTM(13, 50, num_layers=3)
        >>> x, h, c = torch.randn(2, 13), torch.zeros(3, 2, 50), torch.zeros(3, 2, 50)
        >>> with torch.no_grad():
        ...     y, h1, c1 = lstm_step(lstm, x, h, c)
        ...     ref, (h_ref, c_ref) = lstm(x.unsqueeze(0), (h, c))
        >>> bool(torch.allclose(y, ref[0], atol=1e-6) and torch.allclose(c1, c_ref, atol=1e-6))
        True
    """
    if x.ndim != 2:
        raise ValueError(f"x must have shape (N, input_size), got {tuple(x.shape)}")
    n = lstm.hidden_size
    hs, cs = [], []
    for k, (w_ih, w_hh, b_ih, b_hh) in enumerate(lstm.all_weights):
        gates = torch.addmm(b_ih, x, w_ih.t()).addmm_(h[k], w_hh.t()).add_(b_hh)
        s = torch.sigmoid(gates)
        c_k = torch.addcmul(s[:, n : 2 * n] * c[k], s[:, :n], torch.tanh(gates[:, 2 * n : 3 * n]))
        x = s[:, 3 * n :] * torch.tanh(c_k)
        hs.append(x)
        cs.append(c_k)
    return x, torch.stack(hs), torch.stack(cs)
