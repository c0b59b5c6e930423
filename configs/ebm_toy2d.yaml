# Energy-based model on a 2-D toy density, trained by contrastive divergence with
# persistent ULA chains (replay buffer). Other toy sets and samplers by override:
#   python scripts/train.py --config configs/ebm_toy2d.yaml
#   python scripts/train.py --config configs/ebm_toy2d.yaml --set data.name=two_moons --set model.grid_reference=two_moons
#   python scripts/train.py --config configs/ebm_toy2d.yaml --set data.name=checkerboard --set model.grid_reference=checkerboard
#   python scripts/train.py --config configs/ebm_toy2d.yaml --set data.name=pinwheel --set model.grid_reference=null
#   python scripts/train.py --config configs/ebm_toy2d.yaml --set model.sampler=mala --set model.step_size=0.05
#   python scripts/train.py --config configs/ebm_toy2d.yaml --set model.sampler=mh --set model.step_size=0.3
# (pinwheel has no closed-form density: its run reports grid_nll, not grid_kl).
model:
  name: ebm
  net: mlp
  hidden: [128, 128]
  activation: gelu
  sampler: ula
  step_size: 0.02
  mcmc_steps: 10
  init: buffer
  buffer_size: 1024
  reinit_prob: 0.05
  init_range: [-4.0, 4.0]
  energy_reg: 0.0
  sample_steps: 500
  grid_resolution: 180
  grid_reference: eight_gaussians
data:
  name: eight_gaussians
train:
  steps: 1500
  batch_size: 256
  lr: 3.0e-3
  seed: 0
  ema_decay: 0.99
  eval_every: 100
  checkpoint_every: 500
out_dir: runs/ebm_toy2d
