# @package _global_
# `cnmp train data=FILE`: a demo file of your own, trained with the packaged defaults (no task's overrides);
# data=FILE sets task.dataset and task.name (the task the file records)
task:
  name: file
  dataset: ???
