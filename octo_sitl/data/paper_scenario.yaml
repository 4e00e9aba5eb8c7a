# The paper's flight (Sec. 5.3, SPEC §6): 1 m per axis in the sequence -Z, X, Y, -X, Z,
# with the Gaussian roll disturbance D_phi(t) = a exp(-(t - b)^2 / (2 c^2)) of Fig. 7.
name: paper
duration_s: 30.0
initial: {x: 0.0, y: 0.0, z: 0.0, psi: 0.0}   # reference values before the first change (m, rad)
profile: smooth          # smooth: quintic transition of transition_s; step: jump at t_s
transition_s: 2.0
changes:                 # reference changes (NED, metres; psi in radians)
  - {t_s: 0.0, z: -1.0}  # take off to 1 m altitude
  - {t_s: 6.0, x: 1.0}
  - {t_s: 12.0, y: 1.0}
  - {t_s: 18.0, x: 0.0}
  - {t_s: 24.0, z: 0.0}  # land
disturbance:
  amplitude_N_m: 4.0     # a
  peak_time_s: 9.0       # b
  width_s: 1.0           # c (standard deviation)
  placement: command     # command: added to the commanded roll torque (Fig. 15a); body: in Eq. (4)
