# @package _global_
task:
  name: obstacle2d
  dataset: datasets/obstacle2d.h5
model:
  time_init: 3    # lowest validation error of 0, 3, 5, 10, 30 on this task (docs/sweeps/time-init.md)
  value_init: 10  # steep units on the observed values (docs/sweeps/obstacle2d-noise.md, sweep 16 against 12-20)
trainer:
  # with value_init 10, more of 300 validation conditions avoided in every seed than the earlier bend noise
  # 0.1 on the sample's own demo; no other setting swept avoids clearly more (obstacle2d-noise.md, sweep 16)
  bend_noise: 0.3     # bend each sample's demo through a point off the demos
  bend_nearest: true  # ... the demo nearest to that point
