# @package _global_
task:
  name: ur10-visual
  dataset: datasets/ur10-visual.h5
trainer:
  n_max: 3
  batch_size: 64
  beta_nll: 1.0
  val_condition_at: [0.0, 1.0]  # its runs are given points at the start and the place target (docs/sweeps/visual-validation.md)
model:
  image_head: keypoints  # the obstacles' positions as spatial soft-argmax keypoints (docs/sweeps/visual-keypoints.md)
