# Two-layer Markovian hierarchical VAE on digits (Bernoulli likelihood, binarized at 0.5),
# with KL warm-up and free bits against posterior collapse.
# python scripts/train.py --config configs/hvae_digits.yaml
model:
  name: hvae
  latent_dims: [16, 8]
  hidden: [256, 256]
  likelihood: bernoulli
  kl_warmup_steps: 500
  free_bits: 0.25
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
out_dir: runs/hvae_digits
