# Continuous-time VDM on digits (17 levels on [-1, 1]), learned monotone gamma(t), small UNet.
# The loss is the negative ELBO per dimension; bits/dim as for ddpm_digits.
# v-prediction: eps_hat = sigma z + alpha v enters the ELBO; x0 = alpha z - sigma v stays
# bounded where alpha(1) is small (eps-prediction divides by it in the ODE samplers).
# python scripts/train.py --config configs/vdm_digits.yaml
model:
  name: vdm
  gamma_min: -13.3
  gamma_max: 5.0
  learned_schedule: true
  prediction: v
  antithetic: true
  channels: [32, 64]
  emb_dim: 64
  sampler: dpmpp_2m
  nfe: 20
  data_levels: 17
  data_range: [-1.0, 1.0]
data:
  name: digits
  pixel_range: signed
train:
  steps: 4000
  batch_size: 128
  lr: 2.0e-3
  seed: 0
  eval_every: 500
  checkpoint_every: 1000
  ema_decay: 0.995
  fid_samples: 500
out_dir: runs/vdm_digits
