"""Multiple importance sampling heuristics (Veach 1997, Ch. 9; the course's Eq. 16).

For techniques ``i = 1 .. T`` taking ``n_i`` samples with densities ``p_i(x)``
(all in the same measure), the weights

    balance:  w_i(x) = n_i p_i(x) / sum_j n_j p_j(x)
    power:    w_i(x) = (n_i p_i(x))^beta / sum_j (n_j p_j(x))^beta     (beta = 2)

sum to one wherever some ``p_j > 0``, which keeps the combined estimator
``sum_i (1/n_i) sum_k w_i f / p_i`` unbiased. Shapes: densities ``(T, N)`` or pairs of ``(N,)``.
"""

from __future__ import annotations

import torch

__all__ = ["mis_weights", "power_heuristic", "balance_heuristic"]


def mis_weights(pdfs: torch.Tensor, counts=None, heuristic: str = "balance",
                beta: float = 2.0) -> torch.Tensor:
    """Weights ``(T, N)`` of ``T`` techniques for ``N`` samples given densities ``(T, N)``.

    ``counts`` ``(T,)`` sample numbers ``n_i`` (default all ones). Rows where every
    density is zero get zero weight (no technique could have made that sample).
    """
    if heuristic not in ("balance", "power"):
        raise ValueError(f"heuristic: expected 'balance' or 'power', got {heuristic!r}")
    pdfs = pdfs.clamp(0.0, 1e30)       # an infinite density (grazing light) must not give NaN
    if counts is not None:
        pdfs = pdfs * torch.as_tensor(counts, dtype=pdfs.dtype, device=pdfs.device)[:, None]
    if heuristic == "power":
        # Divide by the largest density first so that x^beta cannot overflow.
        pdfs = pdfs / pdfs.amax(0, keepdim=True).clamp_min(1e-38)
        pdfs = pdfs ** beta
    total = pdfs.sum(0, keepdim=True)
    return torch.where(total > 0, pdfs / total.clamp_min(1e-38), torch.zeros_like(pdfs))


def power_heuristic(pdf_a: torch.Tensor, pdf_b: torch.Tensor) -> torch.Tensor:
    """Power-heuristic (beta = 2) weight of technique ``a`` against ``b``, ``(N,)``.

    ``a^2 / (a^2 + b^2)`` written as ``1 / (1 + (b / a)^2)``, which cannot
    overflow; zero where ``a = 0`` (also where both are zero, as in :func:`mis_weights`).
    """
    a, b = pdf_a.clamp(0.0, 1e30), pdf_b.clamp(0.0, 1e30)
    ### BEGIN SOLUTION pathtrace.2
    # Divide by 1 where a = 0: the discarded branch's inf would make autograd's gradient NaN.
    r = b / torch.where(a > 0, a, 1.0)
    return torch.where(a > 0, 1.0 / (1.0 + r * r), 0.0)
    ### END SOLUTION
    #: # TODO(pathtrace.2): a^2 / (a^2 + b^2) without overflow; 0 where a = 0.
    #: raise NotImplementedError("pathtrace.2")


def balance_heuristic(pdf_a: torch.Tensor, pdf_b: torch.Tensor) -> torch.Tensor:
    """Balance-heuristic weight ``a / (a + b)`` of technique ``a`` against ``b``, ``(N,)``."""
    a, b = pdf_a.clamp(0.0, 1e30), pdf_b.clamp(0.0, 1e30)
    return torch.where(a > 0, 1.0 / (1.0 + b / torch.where(a > 0, a, 1.0)), 0.0)
