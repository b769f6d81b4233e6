# Tuned by hopper-opt tune from problems/locomotion.yaml, case drag_pid.
# Criterion 0.532769 (OCP), 0.532764 re-simulated; empirical 4.90525.
# Load with: hopper-opt simulate PROBLEM.yaml --gains tuned.yaml (applied to its case only)
# Tuned with: --set tune.stability.max_spectral_radius=0.6 --set tune.starts=4 (a record: not applied by --gains)
case: drag_pid
problem: locomotion
controllers:
  wheel:
    law: pid
    k_p: 126.30920971366496
    k_d: 31.400654009390124
    k_i: 1330.425961766813
parameters:
  K_drag: 0.001
sets:
- tune.stability.max_spectral_radius=0.6
- tune.starts=4
