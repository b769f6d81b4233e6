# Tuned by hopper-opt tune from problems/locomotion.yaml, case drag_pid.
# Criterion 0.510247 (OCP), 0.51024 re-simulated; empirical 4.9055.
# Load with: hopper-opt simulate PROBLEM.yaml --gains tuned.yaml (applied to its case only)
case: drag_pid
problem: locomotion
controllers:
  wheel:
    law: pid
    k_p: 91.7129593993713
    k_d: 35.66970417736837
    k_i: 1715.9064017151409
parameters:
  K_drag: 0.001
