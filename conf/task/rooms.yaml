# @package _global_
task:
  name: rooms
  dataset: datasets/rooms.h5
trainer:
  n_max: 3
  batch_size: 64
  lr: 0.001
  steps: 20000
  beta_nll: 1.0   # plain NLL collapses y to its mean: x (= phase) is fit so well that its sigma dominates
