# A 2-D VAE with a Gaussian likelihood on two moons. Decoder means trace one curve through
# both moons (scripts/sample.py ... --out s.png), the shared decoder variance covers the
# noise around it. The exact test log-likelihood under diffusion_course.data.TwoMoons is
# -2.41 nats per point: this run reaches an IWAE-100 of about -2.97.
# python scripts/train.py --config configs/vae_two_moons.yaml
model:
  name: vae
  latent_dim: 1
  hidden: [128, 128]
  likelihood: gaussian
  decoder_var: shared
  iwae_k: 100
data:
  name: two_moons
train:
  steps: 3000
  batch_size: 256
  lr: 1.0e-3
  eval_every: 250
  checkpoint_every: 1000
out_dir: runs/vae_two_moons
