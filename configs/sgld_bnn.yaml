# Worked problem 3: a Bayesian MLP on scikit-learn's digits; SGLD and SGHMC ensembles vs SGD/MAP.
# Learning rates are for the sum-scale loss L~ (N = 1437 training images).
problem: bnn
hidden: 50
prior_std: 1.0
batch_size: 64
num_steps: 4000
burn_in: 1000
thin: 30
sgd_lr: 5.0e-5
sgld_lr: 1.0e-4
sghmc_lr: 5.0e-6
sghmc_friction: 0.1
num_bins: 15
