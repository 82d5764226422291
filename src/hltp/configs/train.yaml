# Default training configuration of `hltp train` (the paper's Implementation Details where it
# gives a value; the choices it leaves open are explained in docs/training.md).
# Override with `--config FILE.yaml`, `--set section.key=value`, or the dedicated flags.
kind: teacher          # set by the positional argument: teacher | student | student-s | cs-lstm | mha-lstm
seed: 0
ablation: null         # A | B | C | D | E | F (paper's ablation table); null = full model (G)

model:
  overrides: {}        # keyword overrides of the model config, e.g. {hidden_size: 32}

data:
  cache: null          # the `hltp prepare --out` directory; set by --data
  batch_size: 128      # paper: 128
  eval_batch_size: 256
  history_steps: 16    # teacher view, 3 s at 5 Hz; the student uses the most recent 8
  future_steps: 25     # 5 s at 5 Hz
  rate_hz: 5.0
  window: recent       # recent | initial (students only: the oldest history_steps of the 3 s)
  num_workers: 0
  noise_position_m: 0.0        # training-time noise on the history (sd per axis, m); 0 = none
  noise_speed_mps: 0.0         # ... on the speeds (m/s)
  noise_acceleration_mps2: 0.0 # ... on the accelerations (m/s^2)
  train_split: train
  val_split: val

optim:                 # Adam + CosineAnnealingWarmRestarts, learning rate 1e-3 -> 1e-5 (paper)
  lr: 1.0e-3
  lr_min: 1.0e-5
  betas: [0.9, 0.999]
  weight_decay: 0.0
  restart_epochs: 4    # first cosine cycle (T_0), stepped per batch
  restart_mult: 1      # T_mult
  restart_warmup_epochs: 0.0   # linear warm-up from lr_min at the start of every cycle (0: none)
  grad_clip: 10.0      # gradient-norm clipping

loss:
  pretrain_epochs: 4   # MSE-only epochs, then NLL + MSE (multitask) + maneuver CE
  mse_weight: 1.0
  maneuver_weight: 1.0
  sigma_min: 0.01      # m, floor of the Gaussians' sigmas in the NLL and the KL
  rho_max: 0.99
  nll: gt-mode         # gt-mode | mixture
  nll_beta: 0.0        # beta-NLL exponent in [0, 1] (Seitzer et al. 2022) of the gt-mode NLL; 0 = plain NLL

distill:               # student only
  teacher: null        # teacher checkpoint; set by --teacher
  temperature: 3.0     # T
  alpha: 0.5           # ratio alpha; terms scaled by 2 alpha T^2 (= T^2 here)
  modulation: kdm      # kdm | fixed (ablation F)
  init_log_sigma: 0.0
  teacher_outputs: precomputed   # precomputed (once, kept beside the teacher) | online (every batch)

trainer:
  epochs: 16
  max_steps: -1
  accelerator: auto    # cpu | gpu | auto
  devices: 1           # > 1 (or num_nodes > 1): DDP
  num_nodes: 1
  precision: 32-true
  deterministic: warn  # true | false | warn
  limit_train_batches: 1.0
  limit_val_batches: 1.0
  log_every_n_steps: 50
  checkpoint_every_n_steps: 1000   # also refresh checkpoints/last.ckpt this often (0: epoch ends)
  progress_bar: true
  patience: 4          # early stopping: validations without improvement of val/rmse_horizons (0: off); >= restart_epochs
  max_time_min: null   # wall-clock budget in minutes (null: none)
