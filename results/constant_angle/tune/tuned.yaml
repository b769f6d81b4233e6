# Tuned by hopper-opt tune from problems/constant_angle.yaml, case drag_wheel.
# Criterion 0.163666 (OCP), 0.163635 re-simulated; empirical 11.6715.
# Load with: hopper-opt simulate PROBLEM.yaml --case CASE --gains tuned.yaml
case: drag_wheel
controllers:
  wheel:
    law: pid
    k_p: 400.0
    k_d: 100.0
    k_i: 2000.0
parameters:
  K_drag: 0.001
