# A SLURM cluster through submitit, for sweeps: `pip install hydra-submitit-launcher`, then
#   cnmp train -m model.hidden=64,128,256 hydra/launcher=cnmp_slurm hydra.launcher.partition=gpu
# Each point of the sweep becomes one SLURM job running one training (set trainer.device=cuda for GPUs).
defaults:
  - submitit_slurm

timeout_min: 240
nodes: 1
tasks_per_node: 1
cpus_per_task: 8
gpus_per_node: 1
mem_gb: 32
partition: null
array_parallelism: 16
