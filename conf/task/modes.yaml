# @package _global_
task:
  name: modes
  dataset: datasets/modes.h5
trainer:
  steps: 8000
  val_condition_at: [0.7]   # the modes part after t = 0.25: validate where one observation names the mode
