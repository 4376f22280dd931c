steps: 20000
batch_size: 32
lr: 0.001             # Adam; the thesis used 1e-4 with one sample per step (see README)
lr_schedule: cosine  # constant | cosine (decays to lr_min over the run)
lr_min: 0.00001
beta_nll: 0.0         # 0: the thesis's Gaussian NLL; 0.5: beta-NLL, fits hard segments better
expert_loss: mixture  # model.experts > 1: mixture (experts by responsibility, the gate learns it) | cnep
gate_batch_entropy: 0.0    # model.experts > 1: reward for using every expert over a batch (CNEP's term)
gate_sample_entropy: 0.0   # ... and penalty on an undecided gate per sample (CNEP's term)
grad_clip: null       # max gradient norm, e.g. 1.0; null for none
weight_decay: 0.0     # AdamW decoupled weight decay; 0: plain Adam
n_min: 1              # observations per sample: n in [n_min, n_max] (thesis §6.1: [0, n_max])
n_max: 5
n_targets: 16         # query points per sample
channel_subset_prob: 0.3   # chance an observation shows only a random subset of the SM channels
obs_noise: 0.0        # std of noise on the observations in training (network units); targets stay exact
bend_noise: 0.0       # std of a smooth bump on each sample's demo at its first observation, targets too
bend_nearest: false   # with bend_noise: bend the demo nearest to the bent observation, not the sample's own
bend_width: 0.1       # with bend_noise: the bump's std in phase
val_every: 500
patience: null        # stop after this many validations without a new best val_mae (null: every step)
val_condition_at: [0.0]   # phases each validation demo is conditioned on for val_mae (the best checkpoint)
checkpoint_every: 1000
seed: 0
device: cpu           # cpu | cuda | auto
resume: null          # a run folder to continue, e.g. runs/obstacle2d/2026-01-01_12-00-00
loggers: [csv]       # and/or tensorboard (event files in the run folder), mlflow (MLFLOW_TRACKING_URI or ./mlruns.db)
