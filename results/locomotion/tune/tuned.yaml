# Tuned by hopper-opt tune from problems/locomotion.yaml, case drag_pid.
# Criterion 0.510123 (OCP), 0.510116 re-simulated; empirical 4.90525.
# Load with: hopper-opt simulate PROBLEM.yaml --gains tuned.yaml (applied to its case only)
case: drag_pid
problem: locomotion
controllers:
  wheel:
    law: pid
    k_p: 91.71271915864338
    k_d: 35.66970957842498
    k_i: 1715.917642243209
parameters:
  K_drag: 0.001
