# Tuned by hopper-opt tune from problems/locomotion.yaml, case drag_pid.
# Criterion 0.543813 (OCP), 0.543808 re-simulated; empirical 4.9055.
# Load with: hopper-opt simulate PROBLEM.yaml --case CASE --gains tuned.yaml
case: drag_pid
controllers:
  wheel:
    law: pid
    k_p: 124.25371131154107
    k_d: 30.418116871188126
    k_i: 1498.2324546041511
parameters:
  K_drag: 0.001
