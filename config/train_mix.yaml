# Training on field-like layouts (issue 12): the paper's objective and model on a mix of
# families (nco2_ros.instances.generate: uniform, clustered patches, orchard/vineyard rows) and sizes.
# Data-parallel: torchrun --standalone --nproc-per-node K -m nco2_ros.cli.train --config this
objective: reinforce_pop
family: mixed
sizes: [20, 50, 100]         # one size per step, drawn uniformly
num_vertices: 50             # unused while sizes is set
epochs: 100
steps_per_epoch: 50
batch_size: 32               # graphs per rank and step
num_rollouts: 100
num_samples: 100
lr: 0.001
weight_decay: 0.01
grad_clip_value: 0.5
eval_rollouts: 100
model:
  node_dim: 64
  edge_dim: 16
  num_heads: 4
  num_layers: 3
