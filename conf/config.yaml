# cnmp train composes this file with the groups below; override any key on the command line,
# e.g. `cnmp train task=tanh-blend model.sigma_lw=0.1 trainer.steps=5000`.
defaults:
  - model: cnmp
  - trainer: default
  - task: obstacle2d   # last, so a task may tune trainer/model defaults for itself
  - _self_

run_dir: runs

# where `cnmp train -m ...` (Hydra multirun, cnmp_cli/sweep.py) keeps its logs and sweep.csv
hydra:
  job:
    chdir: false
  run:
    dir: ${run_dir}/sweeps/single/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: ${run_dir}/sweeps/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
