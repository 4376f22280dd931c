# @package _global_
# `cnmp train data=FILE`: a demo file of your own, trained with the packaged defaults; data=FILE sets
# task.dataset and task.name (the task the file records). The settings below were chosen on the valid
# splits of the development suite (`python -m studies.generality.sweep`, docs/bench/sweep/sweep.md and
# docs/bench/sweep-varied/sweep.md): the network corrects the mean demo shifted to the observations
# (docs/model.md, "Shifted-mean prior"; model.prior=none gives the thesis's network), and training stops
# 10 validations after the trained network's best. model.start_at_prior stays off (docs/model.md says why).
task:
  name: file
  dataset: ???
model:
  prior: shifted
trainer:
  patience: 10
