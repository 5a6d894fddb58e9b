# Fine-tuning the paper's model (nco2_pop.pt, uniform graphs, N = 50) on field-like layouts
# (issue 12): the same objective on a mix of families (nco2_ros.instances.generate: uniform, clustered
# patches, orchard/vineyard rows) and sizes, starting from the shipped weights.
#   nco2-train --config config/train_fields.yaml --seed 11 --out runs/fields --threads 1
# (the shipped nco2_ros/weights/nco2_fields.pt: 40 epochs, 2,047 s on one CPU thread)
init_weights: paper          # the package's nco2_pop.pt; or a path to a model.pt
objective: reinforce_pop
family: mixed
sizes: [20, 50, 100]         # one size per step, drawn uniformly
epochs: 40
steps_per_epoch: 50
batch_size: 32
num_rollouts: 100
num_samples: 100
lr: 0.0005                   # half the paper's: it starts from trained weights
weight_decay: 0.01
grad_clip_value: 0.5
eval_rollouts: 100
model:
  node_dim: 64
  edge_dim: 16
  num_heads: 4
  num_layers: 3
