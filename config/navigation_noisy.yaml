# The simple navigation task with process noise (Section V-A, second part): Sigma_w = 0.2 I,
# "20% of the input bound", read as a velocity noise std of 0.2 m/s (docs/decisions.md §5); elite 50 %,
# lam linear up to 50000 over K = 50 iterations, Nesterov off. Other values as navigation.yaml.
name: navigation_noisy
description: >-
  The navigation task under velocity noise of 0.2 m/s std; the learned policy is evaluated over
  30 noisy runs.
dt: 0.05
horizon: 10.0
robots: [robot1]
initial_state: [[3.0, 0.3]]
dynamics: {coupling: 0.0, graph: none}
input_bound: 1.0
process_noise: {std: 0.2}
rho_min: 0.05
task:
  - name: phi1
    temporal: "F[0,10]"
    psi: [{type: point, robot: 1, op: within, center: [1.0, 3.5], radius: 0.2}]
    funnel: {rho_max: 0.2, gamma_0: -4.0, gamma_inf: rho_min, t_c: 10.0}
    transform: {beta: 0.8, B: 2.0, xi_c: 0.5}
  - name: phi2
    temporal: "G[0,inf]"
    psi: [{type: point, robot: 1, op: outside, center: [2.5, 2.0], radius: 1.2}]
    funnel: {rho_max: 1.0, gamma_0: rho_min, gamma_inf: rho_min, t_c: 10.0}
    transform: {beta: 0.1, B: 2.0, xi_c: 0.8}
cost: {name: time_to_reach, subtask: 1}
base_law: {type: ppc, gain: 1.0}
pi2:
  iterations: 50
  samples: 100
  elite: 50.0
  h: 10.0
  cov_init: 2.0e-3
  cov_min: 2.0e-4
  lam: {schedule: linear, start: 2.0, end: 50000.0}
  nesterov: false
  cov_center: new
recording: {every: 10}
