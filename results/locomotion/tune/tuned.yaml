# Tuned by hopper-opt tune from problems/locomotion.yaml, case drag_pid.
# Criterion 0.510123 (OCP), 0.510116 re-simulated; empirical 4.90525.
# Load with: hopper-opt simulate PROBLEM.yaml --gains tuned.yaml (applied to its case only)
case: drag_pid
problem: locomotion
controllers:
  wheel:
    law: pid
    k_p: 91.7127191586122
    k_d: 35.669709578425525
    k_i: 1715.9176422430867
parameters:
  K_drag: 0.001
