# @package _global_
task:
  name: rooms
  dataset: datasets/rooms.h5
trainer:
  n_max: 3
  batch_size: 64
  lr: 0.001
  steps: 20000
