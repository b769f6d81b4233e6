# Tuned by hopper-opt tune from problems/standing.yaml, case reaction_wheel.
# Criterion 0.711375 (OCP), 0.711375 re-simulated; empirical 9.2199.
# Load with: hopper-opt simulate PROBLEM.yaml --gains tuned.yaml (applied to its case only)
case: reaction_wheel
problem: standing
controllers:
  wheel:
    law: pd
    k_p: 400.0
    k_d: 40.0
    k_i: 0.0
