"""Hand-made heuristics for Algorithm 1 (the learned one lives in the model)."""

from __future__ import annotations

import math

import torch


def baseline_heatmap(rewards: torch.Tensor, costs: torch.Tensor) -> torch.Tensor:
    """
    Build the paper's baseline ``H_ij = R(v_j) / mean(sCosts(v_i, v_j, S))``.

    ``rewards`` (B, N) and sampled ``costs`` (B, N, N, S) give ``H`` (B, N, N).
    Staying on a vertex is never an option (``-inf`` on the diagonal); an edge
    of zero length makes its target very attractive rather than dividing by 0.
    """
    mean_cost = costs.mean(-1).clamp_min(torch.finfo(costs.dtype).tiny)  # shape: (B, N, N)
    heat = rewards.unsqueeze(1) / mean_cost  # shape: (B, N, N), column j gets R(v_j)
    heat = heat.clamp_max(torch.finfo(heat.dtype).max)  # an infinite logit would poison softmax
    return heat.diagonal_scatter(
        torch.full(heat.shape[:2], -math.inf, dtype=heat.dtype), dim1=-2, dim2=-1
    )
