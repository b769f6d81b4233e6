version: 1
name: bad
model: monopod
initial_state: {phase: flight, y_b: 0, z_b: 0.3, y_t: 0.1, z_t: 0.1}
controllers: {wheel: {law: pd, k_p: 40, k_d: 20}, hip: {law: standing_pd, k_p: 40, k_d: 1}}
simulation: {horizon: 1}
