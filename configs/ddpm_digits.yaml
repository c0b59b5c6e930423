# DDPM on scikit-learn's digits (8x8, 17 intensity levels scaled to [-1, 1]), small UNet.
# Bits/dim use the discretised Gaussian decoder over the 17 levels (no dequantisation noise).
# v-prediction (Salimans & Ho 2022): with the cosine schedule alpha(T-1) ~ 5e-5, and an
# eps-network's error would be multiplied by 1/alpha ~ 2e4 in x0 = (x - sigma eps)/alpha.
# python scripts/train.py --config configs/ddpm_digits.yaml
model:
  name: ddpm
  schedule: cosine
  T: 1000
  prediction: v
  loss: simple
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
out_dir: runs/ddpm_digits
