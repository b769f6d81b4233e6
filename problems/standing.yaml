# Monopod with reaction wheel standing on its leg, Sec. 4.4.1, Table 4.4, Figs 4.8-4.12.
version: 1
name: standing
description: >
  Monopod dropped in flight with 1.3 m/s forward speed; the hip PD (4.13)
  brings the leg upright and keeps it there, the wheel PD (4.12) keeps the
  body level.
model: monopod
parameters:            # Table 4.4 (b)
  g: 9.81 m/s^2
  k: 15000 N/m         # reconstructed: one garbled cell holds k and d (NOTES)
  d: 100 N s/m         # reconstructed: the same garbled cell
  m_rw: 1 kg
  m_b: 3 kg
  m_t: 0.2 kg
  I_rw: 0.002 kg m^2
  I_b: 0.013 kg m^2
  rho_0: 0.2236068 m   # reconstructed: illegible; the initial leg length sqrt(0.1^2 + 0.2^2)
  K_drag: 0
  r_rw: 0.067 m
  b_w: 0.045 m
  b_l: 0.22 m
initial_state:         # Table 4.4 (a)
  phase: flight
  y_b: 0 m
  z_b: 0.3 m
  y_t: 0.1 m
  z_t: 0.1 m
  beta: 0 rad
  alpha: 0 rad
  dy_b: 1.3 m/s
  dz_b: 0 m/s
  dy_t: 1.3 m/s
  dz_t: 0 m/s
  dbeta: 0 rad/s
  dalpha: 0 rad/s
controllers:
  wheel: {law: pd, k_p: 40, k_d: 20}         # Sec. 4.4.1
  hip: {law: standing_pd, k_p: 40, k_d: 1}   # (4.13), Sec. 4.4.1
simulation:
  horizon: 5 s
  dt: 1 ms
cases:
  reaction_wheel: {}
  no_wheel_control:                          # Fig. 4.9
    controllers:
      wheel: {law: none}
tune:
  case: reaction_wheel
  variables:                 # start: the empirical 40/20 of Sec. 4.4.1
    k_p: {lower: 1, upper: 400}
    k_d: {lower: 0.5, upper: 40}   # with I_b = 0.013 kg m^2, k_d/I_b sets the stiffness
  criterion:
    w_alpha: 1.0e4           # 1/rad^2: 0.01 rad of body angle weighs 1
    w_omega: 1
    w_tau: 1
    omega_max: 2000 rad/s    # reconstructed motor limits (not in the thesis)
    tau_max: 30 N m          # reconstructed (not in the thesis)
  horizon: {time: 2 s}
  discretisation: {flight: 16, stance: 100, steps: 20}
  ipopt: {max_iter: 300, tol: 1.0e-8}   # the exact Hessian: 1.25x faster than limited-memory here (IPOPT 5.0 s against 6.3 s, 12 iterations each)
