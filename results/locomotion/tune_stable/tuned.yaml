# Tuned by hopper-opt tune from problems/locomotion.yaml, case drag_pid.
# Criterion 0.53341 (OCP), 0.533405 re-simulated; empirical 4.9055.
# Load with: hopper-opt simulate PROBLEM.yaml --case CASE --gains tuned.yaml
case: drag_pid
controllers:
  wheel:
    law: pid
    k_p: 126.01065891336276
    k_d: 30.880780382835834
    k_i: 1521.6845895546458
parameters:
  K_drag: 0.001
