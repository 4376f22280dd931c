# @package _global_
task:
  name: ur10-pick-place
  dataset: datasets/ur10-pick-place.h5
trainer:
  steps: 30000   # lower validation error than 12 000 in every seed (docs/sweeps/pick-place-steps.md)
  beta_nll: 1.0   # fits the fast segments (the arc, the grasp) that plain NLL leaves underfit
