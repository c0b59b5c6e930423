# VAE on scikit-learn's digits (8x8), Bernoulli likelihood on images binarized at 0.5.
# python scripts/train.py --config configs/vae_digits.yaml
model:
  name: vae
  latent_dim: 8
  hidden: [256, 256]
  likelihood: bernoulli
  iwae_k: 100
data:
  name: digits
  binarize: true
train:
  steps: 3000
  batch_size: 128
  lr: 1.0e-3
  seed: 0
  eval_every: 250
  checkpoint_every: 500
  fid_samples: 1000
out_dir: runs/vae_digits
