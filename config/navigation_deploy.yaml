# The navigation task of navigation.yaml (the same STL task, rho_min and cost) deployed under
# velocity noise of 0.2 m/s and starts up to 0.1 m off (docs/robustness.md). Two changes make
# the policy hold there: it is trained under those conditions with a chance constraint (pi2:
# train_under, risk: each sample rolled out 4 times, its constraint on the 5 % quantile of
# their robustness), with the PI2 settings of navigation_noisy.yaml (K = 50, elite 50 %, lam
# linear to 50000, Nesterov off); and the obstacle's funnel keeps a margin (gamma = 0.1
# instead of rho_min = 0.05), so that the PPC feedback, which sees the noise, holds the robot
# off the obstacle (a feedforward cannot: it is the same in every run).
name: navigation_deploy
description: >-
  Reach the 0.2 m goal at (1.0, 3.5) within 10 s, stay 1.2 m from the obstacle at (2.5, 2.0),
  and minimise the time the goal is first reached with robustness rho_min.
dt: 0.05
horizon: 10.0
robots: [robot1]
initial_state: [[3.0, 0.3]]
dynamics: {coupling: 0.0, graph: none}
input_bound: 1.0
process_noise: {std: 0.0}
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
    funnel: {rho_max: 1.0, gamma_0: 0.1, gamma_inf: 0.1, t_c: 10.0}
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
  train_under: deployment
  risk: {draws: 4, quantile: 0.05}
recording: {every: 5}
deployment: {latency: 0.0, noise_std: 0.2, start_offset: 0.1}
