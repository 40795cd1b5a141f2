# Variants of `stl-pi2 experiment compare` for the ideas beyond the paper (docs/results.md)
plain: {}
per_step: {weighting: per_step}
funnel: {funnel_adapt: shift}
ess30: {temperature: ess, ess_target: 0.3}
dual_s02: {lam_schedule: dual, lam_step: 0.2, lam_margin: 0.005}
ess_dual_m2: {temperature: ess, ess_target: 0.2, lam_schedule: dual, lam_margin: 0.002}
per_robot: {cov_structure: per_robot}
