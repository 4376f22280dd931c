# @package _global_
task:
  name: tanh-blend
  dataset: datasets/tanh-blend.h5
model:
  sigma_lw: 0.1
trainer:
  n_max: 2
