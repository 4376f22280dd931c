# @package _global_
task:
  name: obstacle2d
  dataset: datasets/obstacle2d.h5
model:
  time_init: 3    # lowest validation error of 0, 3, 5, 10, 30 on this task (docs/sweeps/time-init.md)
trainer:
  obs_noise: 0.03  # of 0, 0.03, 0.1, 0.2, 0.3 the one better than none on avoidance, distance from the condition and val error (docs/sweeps/obstacle2d-noise.md)
