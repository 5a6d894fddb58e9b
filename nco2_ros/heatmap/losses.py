"""
Policy-gradient losses over K sampled paths per instance (B instances).

Both return a scalar to *minimize*; scores are treated as constants.
"""

from __future__ import annotations

import torch

from nco2_ros.core.choices import OBJECTIVES
from nco2_ros.core.risk import score
from nco2_ros.heatmap.walk import Rollouts


def reinforce_baseline_loss(scores: torch.Tensor, log_probs: torch.Tensor) -> torch.Tensor:
    """Compute REINFORCE with the shared mean baseline of the K paths: inputs (B, K)."""
    advantage = scores - scores.mean(-1, keepdim=True)
    return -(advantage.detach() * log_probs).mean()


def population_loss(scores: torch.Tensor, best_log_probs: torch.Tensor) -> torch.Tensor:
    """Compute Poppy's (best - second best score) * log Pr[best path]: (B, K), (B,)."""
    top_two = scores.topk(2, dim=-1).values  # (B, 2)
    advantage = top_two[:, 0] - top_two[:, 1]
    return -(advantage.detach() * best_log_probs).mean()


def objective_loss(
    objective: str, rollouts: Rollouts, heatmap: torch.Tensor, p_f: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Loss of ``objective`` for rollouts built with ``heatmap``, and the paths' scores (B, K)."""
    scores = score(rollouts.rewards, rollouts.saa_failure, p_f.to(rollouts.rewards.dtype)[:, None])
    scores_there = scores.to(heatmap.device)  # the walk scores on the CPU, the model maybe not
    if objective == 'reinforce_b':
        return reinforce_baseline_loss(scores_there, rollouts.log_probs(heatmap)), scores
    if objective == 'reinforce_pop':
        if scores.shape[1] < 2:
            raise ValueError('the population objective needs at least 2 rollouts per instance')
        best = scores.argmax(-1, keepdim=True)  # (B, 1): only the best path gets a gradient
        return population_loss(scores_there, rollouts.log_probs(heatmap, best)[:, 0]), scores
    raise ValueError(f'objective must be one of {", ".join(OBJECTIVES)}, got {objective!r}')
