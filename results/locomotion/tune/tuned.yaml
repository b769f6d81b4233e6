# Tuned by hopper-opt tune from problems/locomotion.yaml, case drag_pid.
# Criterion 0.577432 (OCP), 0.577428 re-simulated; empirical 4.9055.
# Load with: hopper-opt simulate PROBLEM.yaml --case CASE --gains tuned.yaml
case: drag_pid
controllers:
  wheel:
    law: pid
    k_p: 99.5753973966198
    k_d: 30.529549554770664
    k_i: 1530.7813955186818
parameters:
  K_drag: 0.001
