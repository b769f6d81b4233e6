# Tuned by hopper-opt tune from problems/locomotion.yaml, case drag_pid.
# Criterion 0.551062 (OCP), 0.551058 re-simulated; empirical 4.90525.
# Load with: hopper-opt simulate PROBLEM.yaml --gains tuned.yaml (applied to its case only)
# Tuned with: --set tune.stability.max_spectral_radius=0.6 (a record: not applied by --gains)
case: drag_pid
problem: locomotion
controllers:
  wheel:
    law: pid
    k_p: 125.4775069865454
    k_d: 29.741018352157777
    k_i: 1925.9275804273097
parameters:
  K_drag: 0.001
sets:
- tune.stability.max_spectral_radius=0.6
