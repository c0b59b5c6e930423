# VP score model (continuous-time DSM, small UNet) on scikit-learn's digits
# (8x8, 17 intensity levels scaled to [-1, 1]). VP SDE with beta in [0.1, 20] (DDPM's linear
# schedule in continuous time). NCSNv2 output s = net / sigma,
# EMA 0.999. Sampled with the PF-ODE (Heun), bits/dim through the PF-ODE.
# python scripts/train.py --config configs/score_digits_vp.yaml
model:
  name: score
  sde: vp
  beta_min: 0.1
  beta_max: 20.0
  loss: dsm
  weighting: sigma2
  output: ncsnv2
  channels: [32, 64]
  emb_dim: 64
  sampler: ode_heun
  nfe: 51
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
  ema_decay: 0.999
  fid_samples: 500
out_dir: runs/score_digits_vp
