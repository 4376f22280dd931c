# @package _global_
task:
  name: ur10-containers
  dataset: datasets/ur10-containers.h5
trainer:
  steps: 10000
