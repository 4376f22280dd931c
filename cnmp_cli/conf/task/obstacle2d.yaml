# @package _global_
task:
  name: obstacle2d
  dataset: datasets/obstacle2d.h5
