# @package _global_
task:
  name: ur10-containers
  dataset: datasets/ur10-containers.h5
model:
  hidden: 256       # 128 wide left the approach 3-6 cm off (the grasp then yaws the box)
  query_layers: 3
trainer:
  steps: 12000
  beta_nll: 1.0   # fits the fast segments (the arc, the grasp) that plain NLL leaves underfit
