# A task no setting of the replanner was chosen on (it was written after them): two ground
# robots cross diagonally through the middle of the field, keeping 0.6 m apart; a third goes
# to the top middle, keeping 0.5 m from each. Written with consensus_deploy.yaml's recipe for
# latency (funnel margins gamma = 0.06, B = 3 on the always-subtasks). docs/replanning.md,
# "Measured", has its figures.
name: crossing
description: >-
  Robots 1 and 2 swap diagonally across a 3 m field within 8 s keeping 0.6 m apart; robot 3
  reaches the top middle within 9 s keeping 0.5 m from both. Minimise input energy.
dt: 0.01
horizon: 10.0
robots: [robot1, robot2, robot3]
initial_state: [[0.5, 0.5], [3.5, 1.0], [2.0, 0.0]]
dynamics: {coupling: 0.1, graph: complete}
input_bound: 1.0
process_noise: {std: 0.0}
rho_min: 0.02
task:
  - name: reach1
    temporal: "F[0,6] G[0,inf]"
    psi: [{type: point, robot: 1, op: within, center: [3.5, 3.5], radius: 0.15}]
    funnel: {rho_max: 0.15, gamma_0: -5.0, gamma_inf: 0.06, t_c: 6.0}
    transform: {beta: 2.0, B: 6.0, xi_c: 0.5}
  - name: reach2
    temporal: "F[0,8] G[0,inf]"
    psi: [{type: point, robot: 2, op: within, center: [0.5, 3.0], radius: 0.15}]
    funnel: {rho_max: 0.15, gamma_0: -5.0, gamma_inf: 0.06, t_c: 8.0}
    transform: {beta: 2.0, B: 6.0, xi_c: 0.5}
  - name: reach3
    temporal: "F[0,9] G[0,inf]"
    psi: [{type: point, robot: 3, op: within, center: [2.0, 3.8], radius: 0.15}]
    funnel: {rho_max: 0.15, gamma_0: -5.0, gamma_inf: 0.06, t_c: 9.0}
    transform: {beta: 2.0, B: 6.0, xi_c: 0.5}
  - name: apart12
    temporal: "G[0,inf]"
    psi: [{type: pair, robots: [1, 2], op: at_least, distance: 0.6}]
    funnel: {rho_max: 1.0, gamma_0: 0.06, gamma_inf: 0.06, t_c: 10.0}
    transform: {beta: 0.2, B: 3.0, xi_c: 0.8}
  - name: apart13
    temporal: "G[0,inf]"
    psi: [{type: pair, robots: [1, 3], op: at_least, distance: 0.5}]
    funnel: {rho_max: 1.0, gamma_0: 0.06, gamma_inf: 0.06, t_c: 10.0}
    transform: {beta: 0.2, B: 3.0, xi_c: 0.8}
  - name: apart23
    temporal: "G[0,inf]"
    psi: [{type: pair, robots: [2, 3], op: at_least, distance: 0.5}]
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
