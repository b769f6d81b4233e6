# Monopod holding its leg at a constant angle, Sec. 5.4.1, Table 5.1, Figs 5.3-5.6.
version: 1
name: constant_angle
description: >
  Monopod starting in stance with the leg at -15 deg; the hip PD (5.6) holds
  the leg at -30 deg, the wheel PID (5.7) keeps the body level, with the plain
  reaction wheel and with the drag wheel.
model: monopod
parameters:            # Table 5.1 (b)
  g: 9.81 m/s^2
  k: 15000 N/m
  d: 100 N s/m
  m_rw: 1 kg
  m_b: 2 kg
  m_t: 0.2 kg
  I_rw: 0.004 kg m^2
  I_b: 0.0156 kg m^2
  rho_0: 0.3 m         # reconstructed: illegible; the initial leg length
  K_drag: 0
  r_rw: 0.09 m
  b_w: 0.06 m
  b_l: 0.3 m
initial_state:         # Table 5.1 (a): toe at the origin, leg 0.3 m at -15 deg
  phase: stance
  y_b: 0.0776 m
  z_b: 0.2898 m
  y_t: 0 m
  z_t: 0 m
  beta: 0 rad
  alpha: 0 rad
controllers:
  wheel: {law: pid, k_p: 40, k_d: 20, k_i: 100}                   # (5.7)
  hip: {law: constant_angle_pd, k_p: 2000, k_d: 500, angle: -30 deg}  # (5.6) on the error
simulation:
  horizon: 5 s
  dt: 1 ms
cases:
  reaction_wheel: {}
  drag_wheel:
    parameters: {K_drag: 4.0e-4 N m s^2}     # Sec. 5.4
tune:
  case: drag_wheel
  variables:                 # start: the case's empirical values (5.7), K_drag of Sec. 5.4
    k_p: {lower: 1, upper: 400}
    k_d: {lower: 0.5, upper: 100}
    k_i: {lower: 0, upper: 2000}
    K_drag: {lower: 1.0e-4, upper: 1.0e-3}   # the realisable range of Sec. 5.4
  criterion:
    w_alpha: 1.0e4           # 1/rad^2: 0.01 rad of body angle weighs 1
    w_omega: 1
    w_tau: 1
    omega_max: 200 rad/s     # reconstructed motor limits (not in the thesis)
    tau_max: 150 N m         # reconstructed: the hip's first kick asks ~141 N m of the wheel
  horizon: {time: 2 s}
  discretisation: {stance: 100, steps: 20}
  ipopt: {max_iter: 300, tol: 1.0e-8, hessian_approximation: limited-memory}   # as fast as the exact Hessian here (IPOPT 14.5 s in 25 iterations against 14.9 s in 29)
