# Energy-based model on scikit-learn's 8x8 digits (gray levels in [0, 1]), trained by
# contrastive divergence with short-run chains: every negative runs 20 steps from uniform
# noise (Nijkamp et al. 2019), and samples are drawn the same way, so the EBM learns a
# 20-step map from noise to digits rather than a converged density. Negatives and samples
# are clamped to [0, 1] after their chains (a projection, not part of the MCMC).
# The sampler is the decoupled-noise heuristic x' = x + a grad f + sigma xi (a = 1,
# sigma = 0.01), which is NOT ULA: it is ULA on p^(1/T) with T = sigma^2 / (2a) = 5e-5.
# Proper ULA (sigma = sqrt(2a)) leaves per-pixel noise that only energies spanning
# thousands of nats could sharpen; --set model.sampler=ula --set model.noise_scale=0
# --set model.step_size=0.002 runs it for comparison.
# Persistent chains (model.init: buffer) gave far worse samples in this setting (Fréchet
# distance ~100 after 2000 steps against ~5 here). The Fréchet digits distance of 500
# samples is logged at every evaluation.
#   python scripts/train.py --config configs/ebm_digits.yaml
#   python scripts/sample.py --checkpoint runs/ebm_digits/checkpoint.pt --num 64 --out ebm_digits.png
model:
  name: ebm
  net: mlp
  hidden: [256, 256]
  activation: gelu
  sampler: decoupled_noise
  step_size: 1.0
  noise_scale: 0.01
  mcmc_steps: 20
  init: noise
  init_range: [0.0, 1.0]
  clamp: true
  energy_reg: 1.0
  sample_steps: 20
  sample_from: noise
data:
  name: digits
train:
  steps: 2000
  batch_size: 128
  lr: 3.0e-4
  seed: 0
  ema_decay: 0.99
  eval_every: 250
  checkpoint_every: 500
  fid_samples: 500
out_dir: runs/ebm_digits
