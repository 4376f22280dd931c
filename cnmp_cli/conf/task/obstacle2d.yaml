# @package _global_
task:
  name: obstacle2d
  dataset: datasets/obstacle2d.h5
model:
  time_init: 3    # lowest validation error of 0, 3, 5, 10, 30 on this task (docs/sweeps/time-init.md)
trainer:
  bend_noise: 0.1  # lowest val error of 0, 0.05, 0.1, 0.2, 0.3, and the most validation conditions off the demos avoided (docs/sweeps/obstacle2d-noise.md, sweeps 5-6)
