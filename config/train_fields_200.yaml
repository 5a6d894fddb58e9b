# Tried, not shipped (issue 12: "sizes from about 20 to 200"): the default model (nco2_fields.pt)
# fine-tuned 10 more epochs on the mix of config/train_fields.yaml with N = 200 added, at half its
# learning rate. 1,321 s on one CPU thread; its first plans stayed within about 1 % of the
# default's on held-back graphs of every family and size (model card, Limitations).
#   nco2-train --config config/train_fields_200.yaml --seed 13 --out runs/fields200 --threads 1
init_weights: default        # the package's nco2_fields.pt
objective: reinforce_pop
family: mixed
sizes: [20, 50, 100, 200]    # one size per step, drawn uniformly
epochs: 10
steps_per_epoch: 50
batch_size: 32
num_rollouts: 100
num_samples: 100
lr: 0.00025
weight_decay: 0.01
grad_clip_value: 0.5
eval_rollouts: 100
model:
  node_dim: 64
  edge_dim: 16
  num_heads: 4
  num_layers: 3
