# Score model on the 2-D eight Gaussians trained by sliced score matching (Song et al. 2019)
# on NCSN's 20 noise levels of the VE SDE, Rademacher projections, lambda = sigma^2, with the
# variance reduction of SSM-VR (1/2 ||s||^2 in place of 1/2 (v^T s)^2; Song et al. 2019, Eq. 9).
# python scripts/train.py --config configs/score_toy2d_ssm.yaml
model:
  name: score
  sde: ve
  sigma_min: 0.01
  sigma_max: 8.1
  loss: ssm
  levels: 20
  projection: rademacher
  num_projections: 1
  variance_reduction: true
  output: ncsnv2
  width: 128
  depth: 3
  emb_dim: 64
  sampler: annealed_langevin
  nfe: 501
  steps_per_level: 5
  langevin_eps: 2.0e-4
data:
  name: eight_gaussians
train:
  steps: 4000
  batch_size: 256
  lr: 2.0e-3
  seed: 0
  eval_every: 500
  checkpoint_every: 1000
  ema_decay: 0.999
out_dir: runs/score_toy2d_ssm
