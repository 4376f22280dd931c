# @package _global_
task:
  name: obstacle2d
  dataset: datasets/obstacle2d.h5
model:
  time_init: 3    # lowest validation error of 0, 3, 5, 10, 30 on this task (docs/sweeps/time-init.md)
