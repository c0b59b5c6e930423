# Energy-based model on a 2-D toy density, trained by contrastive divergence with
# persistent ULA chains (replay buffer). Tuned for 8 Gaussians: grid KL(true || model)
# after 1500 steps, median of the last 5 evaluations, median [min, max] over 5 seeds:
# ULA 0.101 [0.071, 0.126], MALA 0.071 [0.036, 0.092], MH 0.067 [0.062, 0.081]; plain CD-10 from the data
# (model.init=data) 0.330 [0.217, 0.474] (benchmarks/ebm.md).
#   python scripts/train.py --config configs/ebm_toy2d.yaml
#   python scripts/train.py --config configs/ebm_toy2d.yaml --set model.sampler=mala --set model.step_size=0.05
#   python scripts/train.py --config configs/ebm_toy2d.yaml --set model.sampler=mh --set model.step_size=0.3
# The thinner sets need a gentler run: lr 1e-3 and a small energy regularizer, which pins
# the free constant of f (without it f drifts and the run stops with exploding energies).
# Measured with seed 0 after 1500 steps: two moons KL 0.19, checkerboard KL 0.28 (default
# settings), pinwheel held-out grid NLL 2.59 (no closed-form density, so no KL).
#   python scripts/train.py --config configs/ebm_toy2d.yaml --set data.name=two_moons --set model.grid_reference=two_moons --set train.lr=1e-3 --set model.energy_reg=0.01
#   python scripts/train.py --config configs/ebm_toy2d.yaml --set data.name=checkerboard --set model.grid_reference=checkerboard
#   python scripts/train.py --config configs/ebm_toy2d.yaml --set data.name=pinwheel --set model.grid_reference=null --set train.lr=1e-3 --set model.energy_reg=0.01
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
