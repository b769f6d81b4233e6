# Tuned by hopper-opt tune from problems/constant_angle.yaml, case drag_wheel.
# Criterion 0.183479 (OCP), 0.183479 re-simulated; empirical 11.6715.
# Load with: hopper-opt simulate PROBLEM.yaml --gains tuned.yaml (applied to its case only)
case: drag_wheel
problem: constant_angle
controllers:
  wheel:
    law: pid
    k_p: 400.0
    k_d: 18.029065321686183
    k_i: 2000.0
parameters:
  K_drag: 0.001
