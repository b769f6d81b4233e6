# Tuned by hopper-opt tune from problems/locomotion.yaml, case drag_pid.
# Criterion 0.532399 (OCP), 0.532395 re-simulated; empirical 4.90525.
# Load with: hopper-opt simulate PROBLEM.yaml --gains tuned.yaml (applied to its case only)
# Tuned with: --set tune.stability.max_spectral_radius=0.6 --set tune.starts=4 --set tune.ipopt.max_wall_time=60 (a record: not applied by --gains)
case: drag_pid
problem: locomotion
controllers:
  wheel:
    law: pid
    k_p: 126.10832563322155
    k_d: 31.057966010335605
    k_i: 1456.9875147040796
parameters:
  K_drag: 0.001
sets:
- tune.stability.max_spectral_radius=0.6
- tune.starts=4
- tune.ipopt.max_wall_time=60
