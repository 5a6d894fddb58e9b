# Fine-tuning the default model (nco2_fields.pt) on candidate graphs of hundreds to thousands
# of sites (issue 23): each vertex's 16 nearest and its goal edge, as the walks of graphs
# beyond DENSE_VERTICES (500) run; the same objective and families, the paper's budgets.
#   nco2-train --config config/train_candidates.yaml --seed 17 --out runs/candidates --threads 1
init_weights: default        # nco2_fields.pt; or a path to a model.pt
candidates: 16
objective: reinforce_pop
family: mixed
sizes: [200, 500, 1000, 2000]  # one size per step, drawn uniformly
epochs: 30
steps_per_epoch: 20
batch_size: 8
num_rollouts: 100
num_samples: 100
lr: 0.00025                  # a quarter of the paper's: it starts from trained weights
weight_decay: 0.01
grad_clip_value: 0.5
eval_rollouts: 100
model:
  node_dim: 64
  edge_dim: 16
  num_heads: 4
  num_layers: 3
