# @package _global_
task:
  name: ur10-pick-place
  dataset: datasets/ur10-pick-place.h5
trainer:
  steps: 10000
