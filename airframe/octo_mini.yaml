# octo_mini: the octorotor mini-UAV of the paper (Tables 1-7) and ../shared/SPEC.md §2.
# Every number the simulator and controller use comes from this file; units are in the keys.
# Frames: body FRD (x forward, y right, z down), world NED.
name: octo_mini

vehicle:
  mass_kg: 1.772                        # m, Table 6
  gravity_m_s2: 9.81                    # g, Table 6
  arm_length_m: 0.115                   # d, Table 6: centre of gravity to each rotor axis
  # Not in the paper (Sec. 6 names 2205 2300 KV motors with eight-blade propellers, no size):
  # assumed 5 inch (127 mm), the size such motors usually swing. The hull sphere below is
  # arm_length_m + propeller_radius_m = 0.1785 m.
  propeller_radius_m: 0.0635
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
  # What the roll, pitch and yaw schedulers read as rate error with these tables (a gain set
  # may declare its own): rate_error, the paper's |Omega~| = |Omega_d - Omega| with Omega_d = 0
  # at an attitude setpoint (for roll |p|), unfiltered; or filtered_setpoint_rate,
  # |Omega_ref - Omega| against the attitude setpoint's rate, low-passed with 0.3 s
  # (docs/gain_sets.md).
  attitude_rate_input: rate_error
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

# The hull that meets a world's walls, pipes and ceiling (octo_sitl/physics/collision.py;
# docs/worlds.md). Not in the paper. Defaults: radius vehicle.arm_length_m +
# vehicle.propeller_radius_m, crash speed ground.crash_speed_m_s.
hull:
  shape: sphere            # the only shape so far
  crash_speed_m_s: 2.0     # hitting a surface faster than this (normal speed) is a crash

# Aerodynamic drag (not in the paper): force rho C_D A |V_air - V| (V_air - V) / 2, used only by
# the `dryden` wind model (octo_sitl/physics/turbulence.py). An assumed value for a 0.3 m frame.
aero:
  drag_area_m2: 0.05       # C_D A

# ---------------------------------------------------------------------------------------------
# PX4 SITL bridge (`octo-sitl plant`, `octo-sitl airframe px4`, `octo-sitl px4`; docs/px4.md).

# HIL_ACTUATOR_CONTROLS.controls[i] is PX4 output i+1 (PWM_MAIN_FUNC(i+1) = 101 + i = motor
# i+1, in [0, 1], all 0 while disarmed). channels[k] is the controls index driving rotor
# m(k+1) above. Map u in [0, 1] -> rotor speed command (omega_min/max = motors.speed_min/max_rpm):
#   linear_speed:  omega = omega_min + u (omega_max - omega_min)      (PX4: THR_MDL_FAC ~ 0.94)
#   linear_thrust: omega^2 = omega_min^2 + u (omega_max^2 - omega_min^2)  (PX4: THR_MDL_FAC 0)
# Armed bit (128) of `mode` clear -> every rotor commanded to 0. NaN -> 0, +-inf and values
# outside [0, 1] are clamped and counted.
actuators:
  map: linear_speed
  channels: [0, 1, 2, 3, 4, 5, 6, 7]
  motor_time_constant_s: 0.02      # first-order rotor-speed lag in SITL (motors.time_constant_s stays the paper's 0)

# Sensor models of the plant (octo_sitl/physics/sensors.py); defaults from SPEC §7.
# White noise of density N sampled at f Hz has sigma N sqrt(f); biases are Gauss-Markov
# processes (stationary sigma, correlation time) starting from a draw of their distribution.
sensors:
  seed: 1                          # one generator for all noise: same seed, same sensor stream
  accelerometer:                   # 250 Hz, every HIL_SENSOR
    noise_density_m_s2_sqrtHz: 6.4e-3
    bias_sigma_m_s2: 0.05
    bias_correlation_time_s: 300.0
  gyroscope:
    noise_density_rad_s_sqrtHz: 8.7e-4
    bias_sigma_rad_s: 1.0e-3
    bias_correlation_time_s: 1000.0
  magnetometer:
    rate_hz: 100.0
    noise_density_gauss_sqrtHz: 4.0e-4
    field: wmm                     # wmm: World Magnetic Model at home; or {declination_deg, inclination_deg, strength_gauss}
    wmm_decimal_year: 2025.5
  barometer:                       # ISA pressure at the altitude AMSL
    rate_hz: 50.0
    noise_Pa: 1.0
    bias_Pa: 0.0
  gps:
    rate_hz: 10.0
    delay_s: 0.1                   # the airframe's .post file sets EKF2_GPS_DELAY to match
    position_noise_horizontal_m: 0.05
    position_noise_vertical_m: 0.1
    position_error_horizontal_sigma_m: 0.2   # slow (Gauss-Markov) position error
    position_error_vertical_sigma_m: 0.3
    position_error_correlation_time_s: 100.0
    velocity_noise_m_s: 0.05
    reported_eph_m: 0.5            # sent as eph in cm (PX4 requires <= 3 m)
    reported_epv_m: 0.8            # sent as epv in cm (PX4 requires <= 5 m)
    satellites: 10

# PX4 airframe files generated by `octo-sitl airframe px4` into airframe/px4/.
px4:
  sitl_autostart: 22800            # posix SITL ID (22000-22999: custom models)
  sitl_model: none_octo_mini       # file init.d-posix/airframes/<ID>_<model>
  hardware_autostart: 8800         # Pixhawk ID (8000-8999: octorotor X)
  hardware_model: octo_mini        # file init.d/airframes/<ID>_<model>
  title: octo_mini PIV fuzzy octorotor mini-UAV

# ---------------------------------------------------------------------------------------------
# Gain sets for real loop rates (octo_sitl/control/gain_sets.py; derivation and measurements in
# docs/gain_sets.md). The paper's tables need ~10 kHz (SPEC §4: kv T / J < 2). A gain set keeps
# the fuzzy inputs, terms and Table 1 rules and multiplies every term point of each output
# universe (kp, kv, ki) of each system by `scale`, so every scheduled gain scales by exactly that
# factor; fixed_gains are scaled alike. The name `paper` is reserved for the unscaled tables.
gain_sets:
  px4_250hz:
    description: >-
      PX4-like 250 Hz loop with 20 ms first-order motor lag, robust to 2-3 extra control steps
      of transport delay (docs/gain_sets.md). Attitude Z-level gains proportional to inertia:
      sampled chain (y, roll, lag, delay) damping >= 0.18 at 20 ms lag with 0-3 extra steps
      and at 30 ms with 0-2; roll integral ki = 27.7 N m/(rad s) keeps the 4 N m command
      disturbance inside the Z plateau. x/y: sqrt(g kp) = 6.8 rad/s, g kv = 2.1 rad/s.
      z: the paper's kp and kv halved.
    control_rate_hz: 250           # the loop rate it was designed for
    motor_time_constant_s: 0.02    # the motor lag it was designed for
    attitude_rate_input: filtered_setpoint_rate   # schedulers against the setpoint's rate,
    #                                low-passed 0.3 s (docs/gain_sets.md, delay robustness)
    scale:                         # factors on the paper's output universes (Tables 2-5)
      x:     {kp: 1.06,   kv: 0.153,  ki: 1.0}
      y:     {kp: 1.06,   kv: 0.153,  ki: 1.0}
      z:     {kp: 0.5,    kv: 0.5,    ki: 1.0}
      roll:  {kp: 0.0405, kv: 0.0337, ki: 58.8}
      pitch: {kp: 0.0430, kv: 0.0358, ki: 62.4}    # roll x Jyy / Jxx
      yaw:   {kp: 0.0480, kv: 0.0136, ki: 69.8}    # roll's Z-level gains x Jzz / Jxx
  # tuned_250hz: tools/tune_250hz.py (issue 16), study lag20_2steps_physical_tpe_ratiou_capped,
  # seed 0, trial 667 of 668, 188 s (one worker, beside another study), from the paper's sets
  # with nothing taken from px4_250hz: worst RMSE 0.80 cm, 0 % saturated on its 2 flights
  # (inertia 1.2 and 0.8), on 20 verify flights (seed 3) and the 5 x 5 mass x inertia grid,
  # no rotor falsely named; on seed 0's 50 judge flights mean 0.79, worst 0.80 cm, 0 %
  # (px4_250hz 1.22 / 1.93 cm). Loops: attitude 26.5 rad/s, damping 1.07, integral ratio
  # 0.329; x/y 6.77, 0.759, 0.104; z 10.1, 1.76, 0.032 (docs/gain_sets.md, docs/tuning.md).
  tuned_250hz:
    description: >-
      The 250 Hz, 20 ms motor lag, 2 extra steps design point tuned by octo-sitl tune's study
      from the paper's sets (tools/tune_250hz.py --integral ratio-uniform --cap-bandwidth
      --inertia-corners --verify 20 --verify-grid 5 --no-false-detections, seed 0, trial 667):
      within 0.80 cm worst RMSE and 0 % saturated over the mass +-10 %, inertia +-20 % spread
      (docs/tuning.md). Flown by name only; the automatic choice at 250 Hz stays px4_250hz.
    auto: false                    # --gain-set tuned_250hz
    control_rate_hz: 250
    motor_time_constant_s: 0.02
    attitude_rate_input: filtered_setpoint_rate
    scale:                         # factors on the paper's output universes (Tables 2-5)
      x:     {kp: 1.04421,   kv: 0.763388,  ki: 16.518}
      y:     {kp: 1.04421,   kv: 0.763388,  ki: 16.518}
      z:     {kp: 0.965765,  kv: 1.76624,   ki: 689.355}
      roll:  {kp: 0.0667973, kv: 0.0541703, ki: 62.1145}
      pitch: {kp: 0.0709722, kv: 0.057556,  ki: 65.9967}
      yaw:   {kp: 0.0791548, kv: 0.0218304, ki: 73.7534}
  px4_attitude:
    description: >-
      Navigation and altitude layers of the attitude-level companion (SET_ATTITUDE_TARGET) over
      PX4's attitude and rate control (MC_ROLL_P 10: attitude loop ~10 rad/s), at the 250 Hz
      telemetry rate with up to 20 ms of extra latency; reference acceleration fed forward.
      Z-level gains: x/y g kp = 8.8 1/s^2 (wn 3.0 rad/s), g kv = 4.0 1/s (zeta 0.68), ki/kp
      0.02 1/s; z kp/m = 12.6 1/s^2 (wn 3.6 rad/s), kv/m = 5.0 1/s (zeta 0.70). roll/pitch/yaw
      as px4_250hz (unused at the attitude level, where the autopilot's own attitude law flies).
    control_rate_hz: 250
    motor_time_constant_s: 0.02
    attitude_rate_input: filtered_setpoint_rate  # as px4_250hz
    layer: attitude                # navigation and altitude layers only: never chosen for a loop
    #                                flying our attitude layer (gain_sets.LAYERS)
    scale:
      x:     {kp: 0.2,    kv: 0.3,    ki: 0.05}
      y:     {kp: 0.2,    kv: 0.3,    ki: 0.05}
      z:     {kp: 0.12,   kv: 0.25,   ki: 20.0}
      roll:  {kp: 0.0405, kv: 0.0337, ki: 58.8}
      pitch: {kp: 0.0430, kv: 0.0358, ki: 62.4}
      yaw:   {kp: 0.0480, kv: 0.0136, ki: 69.8}
  # paper10k_tuned: tools/tune_paper10k.py (issue 16), study paper10k in runs/p10k_box/study.db,
  # trial 23 of 40 (TPE seed 0, value 0.363; the 60-trial set of docs/tuning.md as trial 0,
  # every x/y/z factor within 1.3x of it); judged on flights 0-199 of the default SPEC
  # (seed 0), none of them flown in the study (docs/tuning.md, "Paper scenario at 10 kHz").
  paper10k_tuned:
    auto: false                    # --gain-set paper10k_tuned (the paper's scenario keeps paper)
    description: >-
      The paper's sets at 10 kHz with the x, y, z kp/kv/ki factors tuned by octo-sitl tune's
      study (tools/tune_paper10k.py --box 1.3 --late 4 --corner 3 --paired, runs/p10k_box,
      trial 23) on 13 flights of seeds 11, 13 and 15 of the default SPEC's uncertainty; on
      flights 0-199 of seed 0 against the paper's: mean overshoot 0.87 against 2.66 %, mean
      settling 1.71 against 2.14 s, RMSE mean 0.57 against 0.80 cm, worst 0.84 against 0.96 cm,
      no crash (docs/tuning.md).
    control_rate_hz: 10000         # the paper's loop rate
    motor_time_constant_s: 0.0     # judged over the default SPEC's 0-5 ms motor lag
    scale:                         # factors on the paper's output universes (Tables 2-5)
      x:     {kp: 1.83520, kv: 0.674178, ki: 0.632770}
      y:     {kp: 2.50102, kv: 1.25330,  ki: 0.609990}
      z:     {kp: 1.49938, kv: 1.44809,  ki: 0.511682}
      roll:  {kp: 1.0,     kv: 1.0,      ki: 1.0}
      pitch: {kp: 1.0,     kv: 1.0,      ki: 1.0}
      yaw:   {kp: 1.0,     kv: 1.0,      ki: 1.0}
