# Tuned by hopper-opt tune from problems/locomotion.yaml, case drag_pid.
# Criterion 0.53341 (OCP), 0.533405 re-simulated; empirical 4.9055.
# Load with: hopper-opt simulate PROBLEM.yaml --gains tuned.yaml (applied to its case only)
# Tuned with: --set tune.stability.max_spectral_radius=0.6 (a record: not applied by --gains)
case: drag_pid
problem: locomotion
controllers:
  wheel:
    law: pid
    k_p: 126.01065891336991
    k_d: 30.880780382837592
    k_i: 1521.6845895547372
parameters:
  K_drag: 0.001
sets:
- tune.stability.max_spectral_radius=0.6
