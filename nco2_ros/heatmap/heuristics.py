"""Hand-made heuristics for Algorithm 1 (the learned one lives in the model)."""

from __future__ import annotations

import math

import torch


def baseline_heatmap(rewards: torch.Tensor, costs: torch.Tensor,
                     targets: torch.Tensor | None = None) -> torch.Tensor:
    """
    Build the paper's baseline ``H_ij = R(v_j) / mean(sCosts(v_i, v_j, S))``.

    ``rewards`` (B, N) and sampled ``costs`` (B, N, N, S) give ``H`` (B, N, N);
    on a candidate graph, ``costs`` (B, N, W, S) of the edges to ``targets``
    (B, N, W) give ``H`` (B, N, W).  Staying on a vertex is never an option
    (``-inf`` on the diagonal of a dense graph; a candidate graph has no such
    edge); an edge of zero length makes its target very attractive rather
    than dividing by 0.
    """
    mean_cost = costs.mean(-1).clamp_min(torch.finfo(costs.dtype).tiny)  # shape: (B, N, W)
    if targets is not None:
        b = rewards.shape[0]
        return (rewards[torch.arange(b).view(b, 1, 1), targets] / mean_cost).clamp_max(
            torch.finfo(mean_cost.dtype).max)
    heat = rewards.unsqueeze(1) / mean_cost  # shape: (B, N, N), column j gets R(v_j)
    heat = heat.clamp_max(torch.finfo(heat.dtype).max)  # an infinite logit would poison softmax
    return heat.diagonal_scatter(
        torch.full(heat.shape[:2], -math.inf, dtype=heat.dtype), dim1=-2, dim2=-1
    )
