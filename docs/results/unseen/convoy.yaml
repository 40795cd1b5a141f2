# A task no setting of the replanner was chosen on (it was written after them): a convoy.
# Robot 1 leads to a goal past an obstacle; robot 2 keeps 0.8 +/- 0.1 m from it and robot 3
# 0.8 +/- 0.1 m from robot 2; all three keep 0.9 m from the obstacle. Written with
# consensus_deploy.yaml's recipe for latency (funnel margins gamma = 0.06, B = 3 on the
# always-subtasks). docs/replanning.md, "Measured", has its figures.
name: convoy
description: >-
  Robot 1 reaches (3.5, 3.0) within 8 s and stays; robots 2 and 3 follow in a chain 0.8 +/- 0.1 m
  apart; all stay 0.9 m from the obstacle at (2.5, 1.5). Minimise input energy.
dt: 0.01
horizon: 10.0
robots: [robot1, robot2, robot3]
initial_state: [[1.0, 0.5], [0.2, 0.5], [-0.6, 0.5]]
dynamics: {coupling: 0.1, graph: complete}
input_bound: 1.0
process_noise: {std: 0.0}
rho_min: 0.02
task:
  - name: lead
    temporal: "F[0,8] G[0,inf]"
    psi: [{type: point, robot: 1, op: within, center: [3.5, 3.0], radius: 0.15}]
    funnel: {rho_max: 0.15, gamma_0: -5.0, gamma_inf: 0.06, t_c: 8.0}
    transform: {beta: 2.0, B: 6.0, xi_c: 0.5}
  - name: near12
    temporal: "G[0,inf]"
    psi: [{type: pair, robots: [1, 2], op: at_most, distance: 0.9}]
    funnel: {rho_max: 0.1, gamma_0: 0.06, gamma_inf: 0.06, t_c: 10.0}
    transform: {beta: 0.2, B: 3.0, xi_c: 0.8}
  - name: far12
    temporal: "G[0,inf]"
    psi: [{type: pair, robots: [1, 2], op: at_least, distance: 0.7}]
    funnel: {rho_max: 0.1, gamma_0: 0.06, gamma_inf: 0.06, t_c: 10.0}
    transform: {beta: 0.2, B: 3.0, xi_c: 0.8}
  - name: near23
    temporal: "G[0,inf]"
    psi: [{type: pair, robots: [2, 3], op: at_most, distance: 0.9}]
    funnel: {rho_max: 0.1, gamma_0: 0.06, gamma_inf: 0.06, t_c: 10.0}
    transform: {beta: 0.2, B: 3.0, xi_c: 0.8}
  - name: far23
    temporal: "G[0,inf]"
    psi: [{type: pair, robots: [2, 3], op: at_least, distance: 0.7}]
    funnel: {rho_max: 0.1, gamma_0: 0.06, gamma_inf: 0.06, t_c: 10.0}
    transform: {beta: 0.2, B: 3.0, xi_c: 0.8}
  - name: clear1
    temporal: "G[0,inf]"
    psi: [{type: point, robot: 1, op: outside, center: [2.5, 1.5], radius: 0.9}]
    funnel: {rho_max: 1.0, gamma_0: 0.06, gamma_inf: 0.06, t_c: 10.0}
    transform: {beta: 0.2, B: 3.0, xi_c: 0.8}
  - name: clear2
    temporal: "G[0,inf]"
    psi: [{type: point, robot: 2, op: outside, center: [2.5, 1.5], radius: 0.9}]
    funnel: {rho_max: 1.0, gamma_0: 0.06, gamma_inf: 0.06, t_c: 10.0}
    transform: {beta: 0.2, B: 3.0, xi_c: 0.8}
  - name: clear3
    temporal: "G[0,inf]"
    psi: [{type: point, robot: 3, op: outside, center: [2.5, 1.5], radius: 0.9}]
    funnel: {rho_max: 1.0, gamma_0: 0.06, gamma_inf: 0.06, t_c: 10.0}
    transform: {beta: 0.2, B: 3.0, xi_c: 0.8}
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
  nesterov: false
  nesterov_restart: false
  cov_center: new
recording: {every: 10}
