# Tuned by hopper-opt tune from problems/locomotion.yaml, case drag_pid.
# Criterion 0.520937 (OCP), 0.520931 re-simulated; empirical 4.9055.
# Load with: hopper-opt simulate PROBLEM.yaml --case CASE --gains tuned.yaml
case: drag_pid
controllers:
  wheel:
    law: pid
    k_p: 87.26232888530461
    k_d: 35.557724648222866
    k_i: 1689.4948820204704
parameters:
  K_drag: 0.001
