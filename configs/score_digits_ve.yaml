# VE score model (continuous-time DSM, small UNet) on scikit-learn's digits
# (8x8, 17 intensity levels scaled to [-1, 1]). sigma_max = 10: the training set's largest
# pairwise distance is 9.47 (Song & Ermon 2020, Technique 1). NCSNv2 output s = net / sigma,
# EMA 0.999. Sampled with predictor-corrector (snr 0.16), bits/dim through the PF-ODE.
# python scripts/train.py --config configs/score_digits_ve.yaml
model:
  name: score
  sde: ve
  sigma_min: 0.01
  sigma_max: 10.0
  loss: dsm
  weighting: sigma2
  output: ncsnv2
  channels: [32, 64]
  emb_dim: 64
  sampler: pc
  nfe: 200
  snr: 0.16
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
out_dir: runs/score_digits_ve
