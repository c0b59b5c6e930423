# DDPM on the 2-D eight Gaussians, MLP with time embedding, simple eps loss.
# python scripts/train.py --config configs/ddpm_toy2d.yaml
# python scripts/sample.py --checkpoint runs/ddpm_toy2d/checkpoint.pt --num 2000 --out s.png
model:
  name: ddpm
  schedule: linear
  T: 1000
  prediction: eps
  loss: simple
  width: 128
  depth: 3
  emb_dim: 64
  sampler: dpmpp_2m
  nfe: 20
data:
  name: eight_gaussians
train:
  steps: 3000
  batch_size: 256
  lr: 2.0e-3
  seed: 0
  eval_every: 250
  checkpoint_every: 1000
  ema_decay: 0.995
out_dir: runs/ddpm_toy2d
