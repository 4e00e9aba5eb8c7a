# octo_mini: the octorotor mini-UAV of the paper (Tables 1-7) and ../shared/SPEC.md §2.
# Every number the simulator and controller use comes from this file; units are in the keys.
# Frames: body FRD (x forward, y right, z down), world NED.
name: octo_mini

vehicle:
  mass_kg: 1.772                        # m, Table 6
  gravity_m_s2: 9.81                    # g, Table 6
  arm_length_m: 0.115                   # d, Table 6: centre of gravity to each rotor axis
  thrust_coefficient_N_s2: 4.8853e-7    # c_T, Table 6: f_k = c_T omega_k^2
  torque_coefficient_N_m_s2: 1.4181e-8  # c_Q, Table 6: Q_k = c_Q omega_k^2
  inertia_kg_m2:                        # J, Table 6 and Eq. (7), full symmetric matrix
    Jxx: 0.0048
    Jyy: 0.0051
    Jzz: 0.0079
    Jxy: 2.3420e-8
    Jyz: 1.9100e-8
    Jxz: 8.8301e-7

# Rotor k (1..8) at angle_deg from the nose, clockwise seen from above, at arm_length_m.
# spin ccw: turns counter-clockwise seen from above; its reaction torque yaws the body +psi
# (SPEC §2: s = +1 for rotors 1, 2, 5, 6; -1 for 3, 4, 7, 8).
rotors:
  - {angle_deg: -22.5, spin: ccw}   # m1 (L, -l)
  - {angle_deg: 22.5, spin: ccw}    # m2 (L, l)
  - {angle_deg: 67.5, spin: cw}     # m3 (l, L)
  - {angle_deg: 112.5, spin: cw}    # m4 (-l, L)
  - {angle_deg: 157.5, spin: ccw}   # m5 (-L, l)
  - {angle_deg: 202.5, spin: ccw}   # m6 (-L, -l)
  - {angle_deg: 247.5, spin: cw}    # m7 (-l, -L)
  - {angle_deg: 292.5, spin: cw}    # m8 (l, -L)

motors:
  speed_min_rpm: 1000        # u_min = omega_min^2, Table 7 / Eq. (28)
  speed_max_rpm: 34500       # u_max = omega_max^2, Table 7 / Eq. (28)
  time_constant_s: 0.0       # first-order lag of rotor speed; 0 = ideal (the paper)

limits:
  force_z_N: [-11.76, 11.76]     # F_zd saturation, Table 7 / Eq. (16)
  torque_N_m: [-13.0, 13.0]      # tau saturation for each axis, Table 7 / Eq. (20)
  tilt_max_deg: 20.0             # bound on phi_d, theta_d after Eq. (26); the paper names none (SPEC §4)
  min_cos_tilt: 0.2              # lower bound of cos(phi) cos(theta) in Eq. (18) (the phi, theta < pi/2 guard)

# Mamdani gain schedulers (Sec. 4, SPEC §5). Each term is [a, b, c, d]: membership rises
# from a to b, is 1 from b to c, falls from c to d (a triangle has b == c).
# Z = [a1 a1 a2 a3], SP = [b1 b2 b2 b3], BP = [c1 c2 c3 c3] (Eq. 29).
# Inputs are |error| and |rate error| of the axis, clipped to [0, max of the input's terms];
# each output's universe is [0, max of its terms].
fuzzy:
  terms: [Z, SP, BP]
  # Table 1: rules[i][j] is the output term for error term i and rate-error term j.
  # The same rules for kp, kv and ki in all six systems.
  rules:
    - [Z, Z, SP]
    - [Z, SP, BP]
    - [SP, BP, BP]
  systems:
    roll: &roll_pitch                     # Table 2 (phi~, p~); pitch shares it (theta~, q~)
      error:      {Z: [0, 0, 0.094, 0.14],   SP: [0.11, 0.1571, 0.1571, 0.2042],  BP: [0.17, 0.22, 0.3142, 0.3142]}
      rate_error: {Z: [0, 0, 0.061, 0.13],   SP: [0.095, 0.1571, 0.1571, 0.22],   BP: [0.19, 0.25, 0.3142, 0.3142]}
      kp:         {Z: [0, 0, 64.8, 129.6],   SP: [97.2, 162, 162, 226.8],         BP: [194.4, 259.2, 324, 324]}
      kv:         {Z: [0, 0, 6.48, 12.96],   SP: [9.72, 16.2, 16.2, 22.68],       BP: [19.44, 25.92, 32.4, 32.4]}
      ki:         {Z: [0, 0, 0.45, 1.3],     SP: [0.81, 1.62, 1.62, 2.43],        BP: [1.91, 2.75, 3.24, 3.24]}
    pitch: *roll_pitch
    yaw:                                  # Table 3 (psi~, r~)
      error:      {Z: [0, 0, 0.78, 1.25],    SP: [0.94, 1.57, 1.57, 2.2],         BP: [1.99, 2.35, 3.142, 3.142]}
      rate_error: {Z: [0, 0, 0.074, 0.12],   SP: [0.083, 0.157, 0.157, 0.23],     BP: [0.19, 0.24, 0.314, 0.314]}
      kp:         {Z: [0, 0, 90, 180],       SP: [135, 225, 225, 315],            BP: [270, 360, 450, 450]}
      kv:         {Z: [0, 0, 31.5, 49.5],    SP: [31.5, 67.5, 67.5, 103.5],       BP: [85.5, 103.5, 135, 135]}
      ki:         {Z: [0, 0, 0.86, 1.67],    SP: [0.99, 2.25, 2.25, 3.51],        BP: [2.84, 3.69, 4.5, 4.5]}
    x: &xy                                # Table 4 (x~, vx~); y shares it (y~, vy~)
      error:      {Z: [0, 0, 0.75, 1.2],     SP: [0.9, 1.5, 1.5, 2.1],            BP: [1.8, 2.25, 3, 3]}
      rate_error: {Z: [0, 0, 0.6, 1.18],     SP: [0.73, 1.5, 1.5, 2.24],          BP: [1.8, 2.4, 3, 3]}
      kp:         {Z: [0, 0, 5.76, 11.52],   SP: [8.64, 14.4, 14.4, 20.16],       BP: [17.28, 23.04, 28.8, 28.8]}
      kv:         {Z: [0, 0, 2.09, 3.31],    SP: [1.74, 3.6, 3.6, 5.34],          BP: [5.18, 6.48, 8.64, 8.64]}
      # Printed as is (SPEC §5): SP lies above BP.
      ki:         {Z: [0, 0, 0.28, 0.5],     SP: [2.09, 4.32, 4.32, 6.41],        BP: [0.94, 1.2, 1.44, 1.44]}
    y: *xy
    z:                                    # Table 5 (z~, vz~)
      error:      {Z: [0, 0, 1.25, 2],       SP: [1.5, 2.5, 2.5, 3.5],            BP: [3, 3.75, 5, 5]}
      rate_error: {Z: [0, 0, 2.5, 4],        SP: [2.5, 5, 5, 7.5],                BP: [6, 7.5, 10, 10]}
      # Printed as is (SPEC §5): the last point of BP lies beyond the others.
      kp:         {Z: [0, 0, 240, 480],      SP: [360, 600, 600, 840],            BP: [720, 960, 1200, 2400]}
      kv:         {Z: [0, 0, 54, 86],        SP: [54, 120, 120, 180],             BP: [150, 180, 240, 480]}
      ki:         {Z: [0, 0, 0.12, 0.21],    SP: [0.14, 0.3, 0.3, 0.45],          BP: [0.38, 0.49, 0.6, 0.6]}

# Fixed PIV gains for `--fixed-gains` (no scheduling): the peak of each output's SP term.
fixed_gains:
  roll:  {kp: 162.0, kv: 16.2, ki: 1.62}
  pitch: {kp: 162.0, kv: 16.2, ki: 1.62}
  yaw:   {kp: 225.0, kv: 67.5, ki: 2.25}
  x:     {kp: 14.4, kv: 3.6, ki: 4.32}
  y:     {kp: 14.4, kv: 3.6, ki: 4.32}
  z:     {kp: 600.0, kv: 120.0, ki: 0.3}

# Ground contact and crash detection (not in the paper).
ground:
  crash_speed_m_s: 2.0     # touching the ground faster than this is a crash
  crash_tilt_deg: 60.0     # touching the ground tilted more than this is a crash
