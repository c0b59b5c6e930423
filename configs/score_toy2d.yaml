# Score model on the 2-D eight Gaussians: VE SDE, continuous-time denoising score matching
# with NCSN's weighting lambda = sigma^2, NCSNv2 output s = net(x, t) / sigma(t), EMA 0.999.
# sigma_max = 8.1: the largest pairwise distance of the training set is 8.08
# (diffusion_course.models.score.sigma_max_from_data; Song & Ermon 2020, Technique 1).
# python scripts/train.py --config configs/score_toy2d.yaml
model:
  name: score
  sde: ve
  sigma_min: 0.01
  sigma_max: 8.1
  loss: dsm
  weighting: sigma2
  output: ncsnv2
  width: 128
  depth: 3
  emb_dim: 64
  sampler: pc
  nfe: 200
  snr: 0.16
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
out_dir: runs/score_toy2d
