# Reaction-wheel pendulum of Ch. 2 (Table 2.3), Figs 2.5-2.11.
version: 1
name: pendulum
description: >
  Reaction-wheel pendulum balanced upright from a 10 deg offset by the PD law
  (2.11), with and without a constant disturbance torque, and by the PD law
  with a wheel-speed term (2.17).
model: pendulum
parameters:          # Table 2.3 (b)
  g: 9.81 m/s^2
  m_rw: 1 kg
  m_p: 0.03 kg
  I_rw: 0.0002 kg m^2
  I_p: 0.0062556 kg m^2
  rho_rw: 0.5 m
  rho_p: 0.25 m
initial_state:       # Table 2.3 (a): 10 deg from upright (theta = 180 deg is upright)
  theta: 190 deg
  beta: 0 rad
  dtheta: 0 rad/s
  dbeta: 0 rad/s
controllers:
  pendulum:
    # Reconstructed: the thesis gives no Ch. 2 gains.  Pole placement on the
    # linearisation (2.10): poles -6 and -8 1/s (hopper_opt.controllers.pendulum_pole_placement).
    law: pd
    k_p: 17.3688438 N m/rad
    k_d: 3.6138284 N m s/rad
simulation:
  horizon: 10 s
  dt: 1 ms
cases:
  pd: {}
  pd_disturbed:
    # Reconstructed: the thesis's "small disturbance torque" has no value.
    disturbance: {tau_d: 0.005 N m}
  pd_wheel_speed:
    controllers:
      pendulum:
        # Reconstructed: pole placement on (2.10) with the wheel speed, poles -6, -8, -2 1/s.
        law: pd_wheel_speed
        k_p: 24.5965006 N m/rad
        k_d: 5.4149181 N m s/rad
        k_w: 0.00099548717 N m s/rad
        w_d: 0 rad/s
  pd_wheel_speed_disturbed:
    disturbance: {tau_d: 0.005 N m}
    controllers:
      pendulum:
        law: pd_wheel_speed
        k_p: 24.5965006 N m/rad
        k_d: 5.4149181 N m s/rad
        k_w: 0.00099548717 N m s/rad
        w_d: 0 rad/s
