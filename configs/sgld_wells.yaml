# Worked problem 4: a tilted double well; SGD stays in the shallow basin, SGLD visits the deep one.
problem: wells
a: 2.0
b: 0.5
start: 1.2
chains: 500
num_steps: 4000
lr: 0.01
temperature: 1.0
grad_noise: 1.0
