# Monopod running forward under the SLIP-T gait controller of Ch. 3,
# Sec. 4.4.2 and 5.4.2, Table 4.5, Figs 4.13-4.19, 5.7, 5.8.
version: 1
name: locomotion
description: >
  Forward running at the thesis's targets (apex height 0.23 m, forward speed
  1.5 m/s) under the deadbeat gait controller of Sec. 3.2, with the plain
  reaction wheel (wheel PD, wheel PID) and with the drag wheel (wheel PID).
model: monopod
parameters:            # Table 4.5 (b)
  g: 9.81 m/s^2
  k: 12000 N/m
  d: 72 N s/m
  m_rw: 1 kg
  m_b: 6 kg
  m_t: 0.2 kg
  I_rw: 0.000722 kg m^2
  I_b: 0.23465 kg m^2
  rho_0: 0.19 m        # reconstructed: illegible; the initial leg length (leg at 30 deg)
  K_drag: 0
  r_rw: 0.038 m
  b_w: 0.045 m
  b_l: 0.168 m
initial_state:         # Table 4.5 (a)
  phase: flight
  y_b: 0 m
  z_b: 0.266 m
  y_t: 0.095 m
  z_t: 0.10146 m
  beta: 0 rad
  alpha: 0 rad
  dy_b: 1.2281 m/s
  dz_b: 0.0001 m/s
  dy_t: 1.2281 m/s
  dz_t: 0.0001 m/s
  dbeta: 0 rad/s
  dalpha: 0 rad/s
controllers:
  wheel: {law: pd, k_p: 40, k_d: 20}          # Sec. 4.4.2
  # The gait law: (3.18) about the virtual toe in stance, PD on the absolute leg angle to
  # theta_td in flight.
  hip:
    law: gait
    k_p: 40       # reconstructed: the flight PD gains are not given; those of Sec. 4.4.1
    k_d: 1        # reconstructed: as k_p
  gait:
    apex_height: 0.23 m                       # Sec. 4.4.2
    apex_speed: 1.5 m/s                       # Sec. 4.4.2
    loss_gain: 0.5                            # reconstructed: stride-to-stride loss correction
simulation:
  horizon: 8 s                                # Sec. 4.4.2
  dt: 1 ms
cases:
  rw_pd: {}
  rw_pid:
    # Reconstructed: the gains of the Ch. 4 PID run are not printed; those of (5.7).
    controllers: {wheel: {law: pid, k_p: 40, k_d: 20, k_i: 100}}
  drag_pid:
    parameters: {K_drag: 4.0e-4 N m s^2}      # Sec. 5.4
    controllers: {wheel: {law: pid, k_p: 40, k_d: 20, k_i: 100}}   # (5.7)
  no_wheel_control:                           # Fig. 4.15
    controllers: {wheel: {law: none}}
tune:
  case: drag_pid
  variables:                 # start: the case's empirical values (5.7), K_drag of Sec. 5.4
    k_p: {lower: 1, upper: 400}
    k_d: {lower: 0.5, upper: 100}
    k_i: {lower: 0, upper: 2000}
    K_drag: {lower: 1.0e-4, upper: 1.0e-3}   # the realisable range of Sec. 5.4
  criterion:
    w_alpha: 1.0e4           # 1/rad^2: 0.01 rad of body angle weighs 1
    w_omega: 1
    w_tau: 1
    omega_max: 300 rad/s     # reconstructed motor limits (not in the thesis)
    tau_max: 15 N m          # reconstructed (not in the thesis)
  horizon: {strides: 6}
  discretisation: {flight: 12, stance: 16, steps: 6}
  ipopt: {max_iter: 300, tol: 1.0e-8}
