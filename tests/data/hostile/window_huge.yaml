# a window of 1e20 output intervals: accepted, and the simulator would try to
# build a list of 1e20 output times (load only!)
version: 1
name: hostile
model: monopod
parameters: {k: 15000, d: 100, m_rw: 1, m_b: 3, m_t: 0.2, I_rw: 0.002, I_b: 0.013, rho_0: 0.2236068}
initial_state: {phase: flight, y_b: 0, z_b: 0.3, y_t: 0.1, z_t: 0.1}
controllers: {wheel: {law: pd, k_p: 40, k_d: 20}, hip: {law: standing_pd, k_p: 40, k_d: 1}}
simulation: {horizon: 1, window: 100000000000000000000}
