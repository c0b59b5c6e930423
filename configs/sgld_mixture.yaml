# Worked problem 1: Welling & Teh's mixture posterior (their Sec. 5.1 and Fig. 1).
# The paper's schedule: one example per step, eta decaying 0.01 -> 0.0001 with gamma 0.55.
problem: mixture
data_seed: 4
num_data: 100
chains: 100
batch_size: 1
num_steps: 10000
burn_in: 500
lr_start: 0.01
lr_end: 0.0001
gamma: 0.55
box: [-1.5, 2.5, -3.0, 3.0]
resolution: 40
tv_target: 0.2
