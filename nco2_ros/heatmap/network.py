"""
The learned heuristic: an Edge-augmented Graph Transformer that outputs the heatmap ``H``.

Shape legend for this module:
    B  instances    N  vertices    D  node width (d_h)    E  edge width (d_e)    A  heads
    W  edges kept per vertex (N on a dense graph; see :mod:`nco2_ros.heatmap.walk`)
    C  head width (D / A)

Inputs follow the paper: per vertex (min-max normalized reward, is-start, is-goal) and per edge
(mean sampled cost / budget, P_f, edge leaves the start, edge enters the goal).  When the budget
is given as samples, costs are divided by the mean budget sample.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import torch
from torch import nn

from nco2_ros.heatmap.walk import ProblemBatch

NODE_FEATURES = 3
EDGE_FEATURES = 4
WEIGHTS = Path(__file__).parents[1] / 'weights'
PAPER_WEIGHTS = WEIGHTS / 'nco2_pop.pt'  # the paper's setup: uniform graphs, N = 50
DEFAULT_WEIGHTS = WEIGHTS / 'nco2_fields.pt'  # fine-tuned from it on field layouts (MODEL_CARD)
# The default of candidate graphs (nco2_ros.heatmap.walk): fine-tuned from nco2_fields.pt on them.
CANDIDATE_WEIGHTS = WEIGHTS / 'nco2_candidates.pt'


@dataclass(frozen=True)
class ModelConfig:
    """Sizes of the network (the paper's values by default)."""

    node_dim: int = 64
    edge_dim: int = 16
    num_heads: int = 4
    num_layers: int = 3
    logit_clip: float = 5.0  # EGT clips the dot-product attention logits to [-clip, clip]


def _mlp(in_dim: int, hidden_dim: int, out_dim: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(in_dim, hidden_dim), nn.GELU(), nn.Linear(hidden_dim, out_dim))


class EGTLayer(nn.Module):
    """One EGT layer (Hussain et al., 2022): edges bias and gate attention, which updates edges."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        d, e, a = config.node_dim, config.edge_dim, config.num_heads
        if d % a:
            raise ValueError(f'node_dim {d} must be divisible by num_heads {a}')
        self.num_heads = a
        self.logit_clip = config.logit_clip
        self.node_norm = nn.LayerNorm(d)
        self.edge_norm = nn.LayerNorm(e)
        self.qkv = nn.Linear(d, 3 * d)
        self.gate_bias = nn.Linear(e, 2 * a)
        self.node_out = nn.Linear(d, d)
        self.edge_out = nn.Linear(a, e)
        self.node_ffn_norm = nn.LayerNorm(d)
        self.node_ffn = _mlp(d, 2 * d, d)
        self.edge_ffn_norm = nn.LayerNorm(e)
        self.edge_ffn = _mlp(e, e, e)

    def forward(self, nodes: torch.Tensor, edges: torch.Tensor
                ) -> tuple[torch.Tensor, torch.Tensor]:
        b, n, d = nodes.shape
        a = self.num_heads
        h = self.node_norm(nodes)
        query, key, value = self.qkv(h).view(b, n, 3, a, d // a).unbind(2)  # each (B, N, A, D/A)
        gate, bias = self.gate_bias(self.edge_norm(edges)).chunk(2, dim=-1)  # each (B, N, N, A)
        logits = torch.einsum('bihc,bjhc->bijh', query, key) * (d // a) ** -0.5  # (B, N, N, A)
        logits = logits.clamp(-self.logit_clip, self.logit_clip) + bias
        attention = torch.softmax(logits, dim=2) * torch.sigmoid(gate)  # softmax over targets j
        mixed = torch.einsum('bijh,bjhc->bihc', attention, value).reshape(b, n, d)
        return self._updated(nodes, edges, mixed, logits)

    def _updated(self, nodes: torch.Tensor, edges: torch.Tensor, mixed: torch.Tensor,
                 logits: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Apply the residual updates: nodes from the attention, edges from its logits."""
        nodes = nodes + self.node_out(mixed)
        nodes = nodes + self.node_ffn(self.node_ffn_norm(nodes))
        edges = edges + self.edge_out(logits)
        edges = edges + self.edge_ffn(self.edge_ffn_norm(edges))
        return nodes, edges

    def forward_sparse(self, nodes: torch.Tensor, edges: torch.Tensor, targets: torch.Tensor
                       ) -> tuple[torch.Tensor, torch.Tensor]:
        """
        Apply the layer on kept edges only: ``edges`` (B, N, W, E) lead to ``targets`` (B, N, W).

        Each vertex attends to its row's targets only; with every vertex a
        target it equals :meth:`forward` (the same weights serve both graphs).
        """
        b, n, d = nodes.shape
        a = self.num_heads
        h = self.node_norm(nodes)
        query, key, value = self.qkv(h).view(b, n, 3, a, d // a).unbind(2)  # each (B, N, A, C)
        rows = torch.arange(b, device=nodes.device).view(b, 1, 1)
        near_key, near_value = key[rows, targets], value[rows, targets]  # each (B, N, W, A, C)
        gate, bias = self.gate_bias(self.edge_norm(edges)).chunk(2, dim=-1)  # each (B, N, W, A)
        logits = torch.einsum('bihc,biwhc->biwh', query, near_key) * (d // a) ** -0.5
        logits = logits.clamp(-self.logit_clip, self.logit_clip) + bias  # shape: (B, N, W, A)
        attention = torch.softmax(logits, dim=2) * torch.sigmoid(gate)  # over the row's targets
        mixed = torch.einsum('biwh,biwhc->bihc', attention, near_value).reshape(b, n, d)
        return self._updated(nodes, edges, mixed, logits)


class HeatmapModel(nn.Module):
    """EGT encoder + feed-forward decoder: SOPCC instance features -> heatmap ``H`` (B, N, N)."""

    def __init__(self, config: ModelConfig | None = None) -> None:
        super().__init__()
        self.config = config or ModelConfig()
        c = self.config
        self.node_embedding = _mlp(NODE_FEATURES, c.node_dim, c.node_dim)
        self.edge_embedding = _mlp(EDGE_FEATURES, c.edge_dim, c.edge_dim)
        self.layers = nn.ModuleList(EGTLayer(c) for _ in range(c.num_layers))
        self.decoder = _mlp(c.edge_dim, c.edge_dim, 1)

    def forward(self, node_features: torch.Tensor, edge_features: torch.Tensor,
                targets: torch.Tensor | None = None) -> torch.Tensor:
        """Return the heatmap (B, N, W); ``targets`` (B, N, W) on a candidate graph."""
        nodes = self.node_embedding(node_features)  # (B, N, D)
        edges = self.edge_embedding(edge_features)  # (B, N, W, E)
        for layer in self.layers:
            nodes, edges = (layer(nodes, edges) if targets is None
                            else layer.forward_sparse(nodes, edges, targets))
        return self.decoder(edges).squeeze(-1)  # (B, N, W)

    def heatmap(self, batch: ProblemBatch) -> torch.Tensor:
        """Heatmap for a batch of problems with sampled costs, on the model's device."""
        device = next(self.parameters()).device
        return self(*(tensor.to(device) for tensor in model_inputs(batch)))

    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())


def initialize(model: nn.Module, generator: torch.Generator) -> None:
    """Re-draw every linear layer as PyTorch's default does, but from ``generator``."""
    with torch.no_grad():
        for module in model.modules():
            if isinstance(module, nn.Linear):
                # kaiming_uniform(a=sqrt(5)) is U(-1/sqrt(fan_in), 1/sqrt(fan_in))
                bound = module.in_features ** -0.5
                module.weight.uniform_(-bound, bound, generator=generator)
                module.bias.uniform_(-bound, bound, generator=generator)


def model_inputs(batch: ProblemBatch) -> tuple[torch.Tensor, ...]:
    """Return the model's arguments for ``batch``: its features, and its targets when sparse."""
    if batch.neighbours is None:
        return features(batch)
    return (*features(batch), batch.neighbours)


def features(batch: ProblemBatch) -> tuple[torch.Tensor, torch.Tensor]:
    """Compute the paper's node features, shape (B, N, 3), and edge features, (B, N, W, 4)."""
    b, n = batch.rewards.shape
    rewards = batch.rewards
    low = rewards.min(-1, keepdim=True).values
    span = rewards.max(-1, keepdim=True).values - low
    # All-equal rewards carry no ranking information: they normalize to 1.
    normalized = torch.where(span > 0, (rewards - low) / span.clamp_min(1e-12),
                             torch.ones_like(rewards))
    index = torch.arange(n)
    is_start = (index == batch.start.unsqueeze(1)).to(rewards.dtype)  # (B, N)
    is_goal = (index == batch.goal.unsqueeze(1)).to(rewards.dtype)  # (B, N)
    node_features = torch.stack([normalized, is_start, is_goal], dim=-1)

    budget = batch.budgets.mean(-1).view(b, 1, 1)
    mean_cost = batch.costs.mean(-1) / budget  # (B, N, W)
    w = mean_cost.shape[2]
    p_f = batch.p_f.to(rewards.dtype).view(b, 1, 1).expand(b, n, w)
    from_start = is_start.unsqueeze(2).expand(b, n, w)  # edge (i, j) with i = start
    to_goal = (batch.targets() == batch.goal.view(b, 1, 1)).to(rewards.dtype)  # j = goal
    edge_features = torch.stack([mean_cost, p_f, from_start, to_goal], dim=-1)
    return node_features, edge_features


def save_model(model: HeatmapModel, path: str | Path, **metadata) -> Path:
    """Write weights and config (and any metadata) to a torch file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    state = {name: tensor.cpu() for name, tensor in model.state_dict().items()}
    torch.save({'config': asdict(model.config), 'state_dict': state,
                'metadata': metadata}, path)
    return path


def load_model(path: str | Path | None = None) -> HeatmapModel:
    """
    Load a model saved by :func:`save_model` (default: the shipped weights).

    Raises ValueError naming the file when it is missing, not a valid model file, or
    holds tensors of the wrong shape or with NaN / inf values.
    """
    path = Path(path) if path is not None else DEFAULT_WEIGHTS
    if not path.is_file():
        raise ValueError(f'model weights not found: {path}')
    try:
        saved = torch.load(path, map_location='cpu', weights_only=True)
        model = HeatmapModel(ModelConfig(**saved['config']))
        model.load_state_dict(saved['state_dict'])
    except Exception as error:  # torch raises many types for a corrupt file
        raise ValueError(f'cannot load model weights from {path}: {error}') from None
    # load_state_dict checks names and shapes; a diverged training run leaves NaN or inf.
    broken = [name for name, tensor in model.state_dict().items()
              if tensor.is_floating_point() and not torch.isfinite(tensor).all()]
    if broken:
        raise ValueError(f'model weights in {path} are not finite: {", ".join(broken[:3])}'
                         + (f' and {len(broken) - 3} more' if len(broken) > 3 else ''))
    model.eval()
    return model
