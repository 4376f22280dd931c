# @package _global_
task:
  name: obstacle2d
  dataset: datasets/obstacle2d.h5
model:
  time_init: 3    # lowest validation error of 0, 3, 5, 10, 30 on this task (docs/sweeps/time-init.md)
  value_init: 10  # with nearest-label bend noise 0.3: more of 300 validation conditions avoided in every seed than bend noise 0.1 alone; no other setting swept avoids clearly more (docs/sweeps/obstacle2d-noise.md, sweeps 12-20)
trainer:
  bend_noise: 0.3     # bend each sample's demo through a point off the demos (docs/sweeps/obstacle2d-noise.md, sweeps 5-9)
  bend_nearest: true  # ... labelled with the demo nearest to that point (sweeps 7-9, 12-18)
