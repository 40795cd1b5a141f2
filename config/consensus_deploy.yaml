# The three robots of consensus.yaml (the same STL task, rho_min and cost) deployed with
# commands 50 ms late (5 steps), velocity noise 0.1 m/s and each start up to 0.02 m off
# (docs/robustness.md). Under that latency the shipped PPC law chatters at the edge of its
# funnels (its gain there, up to B = 6, is too high for a 50 ms loop delay) and no feedforward
# holds the task. Two changes to the base law make the policy hold:
# - the funnels whose floor is rho_min = 0.02 keep a margin: gamma = 0.06, so the PPC
#   feedback, which sees the noise, acts before the task's bound;
# - the transforms of phi3..phi7 reach S(1) = B = 3 instead of 6, a gain the delayed loop
#   tolerates.
# It is trained with the paper's PI2 settings, without the conditions (train_under: nominal,
# the default). Measured (docs/results.md, seeds 0-9, 1000 runs each): 97 % of runs meet
# rho_min; the same file trained under the conditions with a chance constraint
# (--set train_under=deployment --set risk_draws=2 --set risk_quantile=0.05) meets only 92 %:
# on this task the robustness comes from the base law, and the noisy rollouts of training
# under the conditions cost the learning more than they teach it (docs/robustness.md).
name: consensus_deploy
description: >-
  Two ground robots reach goals within 7 s keeping 1 +/- 0.1 m apart and 1.2 m from an
  obstacle; the drone stays within 0.1 m of their midpoint from 3 s on. Minimise input energy.
dt: 0.01
horizon: 10.0
robots: [robot1, robot2, robot3]
initial_state: [[3.0, 0.8], [2.0, 0.8], [1.2, 0.7]]
dynamics: {coupling: 0.1, graph: complete}
input_bound: 1.0
process_noise: {std: 0.0}
rho_min: 0.02
task:
  - name: phi1
    temporal: "F[0,7] G[0,inf]"
    psi: [{type: point, robot: 1, op: within, center: [2.0, 4.2], radius: 0.1}]
    funnel: {rho_max: 0.1, gamma_0: -4.0, gamma_inf: 0.06, t_c: 7.0}
    transform: {beta: 2.0, B: 6.0, xi_c: 0.5}
  - name: phi2
    temporal: "F[0,7] G[0,inf]"
    psi: [{type: point, robot: 2, op: within, center: [3.0, 4.2], radius: 0.1}]
    funnel: {rho_max: 0.1, gamma_0: -4.0, gamma_inf: 0.06, t_c: 7.0}
    transform: {beta: 2.0, B: 6.0, xi_c: 0.5}
  - name: phi3
    temporal: "G[0,inf]"
    psi: [{type: pair, robots: [1, 2], op: at_most, distance: 1.1}]
    funnel: {rho_max: 0.1, gamma_0: 0.06, gamma_inf: 0.06, t_c: 10.0}
    transform: {beta: 0.2, B: 3.0, xi_c: 0.8}
  - name: phi4
    temporal: "G[0,inf]"
    psi: [{type: pair, robots: [1, 2], op: at_least, distance: 0.9}]
    funnel: {rho_max: 0.1, gamma_0: 0.06, gamma_inf: 0.06, t_c: 10.0}
    transform: {beta: 0.2, B: 3.0, xi_c: 0.8}
  - name: phi5
    temporal: "G[0,inf]"
    psi: [{type: point, robot: 1, op: outside, center: [2.5, 2.5], radius: 1.2}]
    funnel: {rho_max: 1.0, gamma_0: 0.06, gamma_inf: 0.06, t_c: 10.0}
    transform: {beta: 0.2, B: 3.0, xi_c: 0.8}
  - name: phi6
    temporal: "G[0,inf]"
    psi: [{type: point, robot: 2, op: outside, center: [2.5, 2.5], radius: 1.2}]
    funnel: {rho_max: 1.0, gamma_0: 0.06, gamma_inf: 0.06, t_c: 10.0}
    transform: {beta: 0.2, B: 3.0, xi_c: 0.8}
  - name: phi7
    temporal: "F[0,3] G[0,inf]"
    psi: [{type: centroid, robot: 3, others: [1, 2], op: within, radius: 0.1}]
    funnel: {rho_max: 0.1, gamma_0: -2.0, gamma_inf: 0.06, t_c: 3.0}
    transform: {beta: 1.0, B: 3.0, xi_c: 0.8}
cost: {name: energy}
base_law: {type: ppc, gain: 1.0}
pi2:
  iterations: 50
  samples: 100
  elite: 80.0
  h: 10.0
  cov_init: 2.0e-4
  cov_min: 2.0e-7
  lam: {schedule: log, start: 2.0, end: 10000.0}
  # Algorithm 1's Nesterov momentum is off: its coefficient tends to 1 and accumulates the
  # sampling noise of every theta_t, so the cost climbs to 11-13 (README, fidelity table).
  # nesterov: true with nesterov_restart: true recovers (C = 8.24) but does not beat off (8.18).
  nesterov: false
  nesterov_restart: false
  cov_center: new
recording: {every: 10}
deployment: {latency: 0.05, noise_std: 0.1, start_offset: 0.02}
