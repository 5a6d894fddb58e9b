# The paper's training setup (Algorithm 2, section "Training Setup").
objective: reinforce_pop     # or reinforce_b (shared mean baseline)
num_vertices: 50
epochs: 100
steps_per_epoch: 50
batch_size: 32               # graphs per step
num_rollouts: 100            # K paths per graph
num_samples: 100             # S cost samples per edge
lr: 0.001                    # AdamW
weight_decay: 0.01
grad_clip_value: 0.5         # gradient values clipped to [-0.5, 0.5]
eval_rollouts: 100           # best-of-100 on the four evaluation datasets, every epoch
model:
  node_dim: 64
  edge_dim: 16
  num_heads: 4
  num_layers: 3
