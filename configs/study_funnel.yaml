# Sampler study: Neal's funnel, where fixed-step kernels diverge in the neck.
# Divergences are counted in study.json and printed per kernel.
# dcourse sample-target --config configs/study_funnel.yaml
target: {name: funnel, dim: 5}
kernels:
  - {name: mh, scale: 0.5}
  - {name: mala, step_size: 0.1}
  - {name: hmc, step_size: 0.1, num_leapfrog: 10, jitter: 0.3}
chains: 32
warmup: 500
num_samples: 2000
adapt: auto
metric: cov_error
seed: 0
out_dir: runs/study_funnel
