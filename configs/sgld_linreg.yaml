# Worked problem 2: conjugate Bayesian linear regression; three constant steps and one decay.
problem: linreg
num_data: 50
dim: 2
sigma: 1.0
tau: 1.0
chains: 2000
batch_size: 10
num_steps: 2000
burn_in: 200
lrs: [0.001, 0.01, 0.03]
decay_end: 0.0005
