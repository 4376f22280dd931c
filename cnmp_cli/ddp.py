"""The per-process entry point of distributed training, for torchrun:

    torchrun --standalone --nproc_per_node=2 -m cnmp_cli.ddp task=obstacle2d trainer.steps=20000

(``cnmp train --nproc 2 ...`` runs exactly this.) Each process draws the same global batch and trains on
its share; DistributedDataParallel averages the gradients (gloo on CPU, nccl on GPU); rank 0 writes the run.
"""

from cnmp_cli.train import main

if __name__ == "__main__":
    main()
