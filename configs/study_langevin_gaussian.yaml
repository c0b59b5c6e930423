# Sampler study: ULA, MALA and HMC on a rotated Gaussian with condition number 100,
# the same budget each, error of the mean against wall time (log-log).
# dcourse sample-target --config configs/study_langevin_gaussian.yaml
target: {name: ill_conditioned_gaussian, dim: 10, condition_number: 100.0}
kernels:
  - {name: ula, step_size: 0.005}
  - {name: mala, step_size: 0.01}
  - {name: hmc, step_size: 0.05, num_leapfrog: 10, jitter: 0.3}
chains: 32
warmup: 500
num_samples: 2000
adapt: auto
metric: mean_error
seed: 0
out_dir: runs/study_langevin_gaussian
