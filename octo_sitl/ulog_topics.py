"""PX4 v1.15's ULog topics: the format strings its logger writes ('F' messages, padding fields
included) for the topics octo-sitl logs, its logging intervals and its info keys.

The formats are the uORB layouts PX4 v1.15.4 generates from its msg/ definitions (msg/
VehicleAttitude.msg, VehicleLocalPosition.msg, VehicleGlobalPosition.msg,
VehicleAttitudeSetpoint.msg, VehicleRatesSetpoint.msg, VehicleLocalPositionSetpoint.msg,
TrajectorySetpoint.msg, ActuatorMotors.msg, ActuatorOutputs.msg, SensorCombined.msg,
SensorGps.msg, VehicleStatus.msg, VehicleLandDetected.msg, BatteryStatus.msg,
FailsafeFlags.msg, VehicleAngularVelocity.msg, HomePosition.msg, VehicleControlMode.msg,
ActuatorArmed.msg: fields sorted by size, padded to 8 bytes), read back from a ULog that real
PX4 v1.15.4 SITL wrote here (`octo-sitl px4`, rootfs/log/), so that Flight Review, PlotJuggler
and pyulog see our logs exactly as PX4's. Units are the msg files': timestamps in us since
boot, SI units (m, m/s, rad, rad/s, m/s^2, V, A), lat/lon in degrees, NED frames.

The `*_groundtruth` topics are PX4's simulator truth (vehicle_attitude_groundtruth,
vehicle_local_position_groundtruth, vehicle_global_position_groundtruth,
vehicle_angular_velocity_groundtruth): the formats of vehicle_attitude etc.
"""

from __future__ import annotations

FORMATS: dict[str, str] = {
    'vehicle_attitude': (
        "uint64_t timestamp;uint64_t timestamp_sample;float[4] q;float[4] delta_q_reset;"
        "uint8_t quat_reset_counter;uint8_t[7] _padding0;"),
    'vehicle_local_position': (
        "uint64_t timestamp;uint64_t timestamp_sample;uint64_t ref_timestamp;double ref_lat;"
        "double ref_lon;float x;float y;float z;float[2] delta_xy;float delta_z;float vx;"
        "float vy;float vz;float z_deriv;float[2] delta_vxy;float delta_vz;float ax;float ay;"
        "float az;float heading;float heading_var;float unaided_heading;float delta_heading;"
        "float tilt_var;float ref_alt;float dist_bottom;float eph;float epv;float evh;"
        "float evv;float vxy_max;float vz_max;float hagl_min;float hagl_max;bool xy_valid;"
        "bool z_valid;bool v_xy_valid;bool v_z_valid;uint8_t xy_reset_counter;"
        "uint8_t z_reset_counter;uint8_t vxy_reset_counter;uint8_t vz_reset_counter;"
        "uint8_t heading_reset_counter;bool heading_good_for_control;bool xy_global;"
        "bool z_global;bool dist_bottom_valid;uint8_t dist_bottom_sensor_bitfield;"
        "bool dead_reckoning;uint8_t[5] _padding0;"),
    'vehicle_global_position': (
        "uint64_t timestamp;uint64_t timestamp_sample;double lat;double lon;float alt;"
        "float alt_ellipsoid;float delta_alt;float eph;float epv;float terrain_alt;"
        "uint8_t lat_lon_reset_counter;uint8_t alt_reset_counter;bool terrain_alt_valid;"
        "bool dead_reckoning;uint8_t[4] _padding0;"),
    'vehicle_attitude_setpoint': (
        "uint64_t timestamp;float roll_body;float pitch_body;float yaw_body;"
        "float yaw_sp_move_rate;float[4] q_d;float[3] thrust_body;bool reset_integral;"
        "bool fw_control_yaw_wheel;uint8_t[2] _padding0;"),
    'vehicle_rates_setpoint': (
        "uint64_t timestamp;float roll;float pitch;float yaw;float[3] thrust_body;"
        "bool reset_integral;uint8_t[7] _padding0;"),
    'vehicle_local_position_setpoint': (
        "uint64_t timestamp;float x;float y;float z;float vx;float vy;float vz;"
        "float[3] acceleration;float[3] thrust;float yaw;float yawspeed;"),
    'trajectory_setpoint': (
        "uint64_t timestamp;float[3] position;float[3] velocity;float[3] acceleration;"
        "float[3] jerk;float yaw;float yawspeed;"),
    'actuator_motors': (
        "uint64_t timestamp;uint64_t timestamp_sample;float[12] control;"
        "uint16_t reversible_flags;uint8_t[6] _padding0;"),
    'actuator_outputs': (
        "uint64_t timestamp;uint32_t noutputs;float[16] output;uint8_t[4] _padding0;"),
    'sensor_combined': (
        "uint64_t timestamp;float[3] gyro_rad;uint32_t gyro_integral_dt;"
        "int32_t accelerometer_timestamp_relative;float[3] accelerometer_m_s2;"
        "uint32_t accelerometer_integral_dt;uint8_t accelerometer_clipping;"
        "uint8_t gyro_clipping;uint8_t accel_calibration_count;uint8_t gyro_calibration_count;"),
    'vehicle_gps_position': (
        "uint64_t timestamp;uint64_t timestamp_sample;double latitude_deg;double longitude_deg;"
        "double altitude_msl_m;double altitude_ellipsoid_m;uint64_t time_utc_usec;"
        "uint32_t device_id;float s_variance_m_s;float c_variance_rad;float eph;float epv;"
        "float hdop;float vdop;int32_t noise_per_ms;int32_t jamming_indicator;float vel_m_s;"
        "float vel_n_m_s;float vel_e_m_s;float vel_d_m_s;float cog_rad;"
        "int32_t timestamp_time_relative;float heading;float heading_offset;"
        "float heading_accuracy;float rtcm_injection_rate;uint16_t automatic_gain_control;"
        "uint8_t fix_type;uint8_t jamming_state;uint8_t spoofing_state;bool vel_ned_valid;"
        "uint8_t satellites_used;uint8_t selected_rtcm_instance;bool rtcm_crc_failed;"
        "uint8_t rtcm_msg_used;uint8_t[2] _padding0;"),
    'vehicle_status': (
        "uint64_t timestamp;uint64_t armed_time;uint64_t takeoff_time;"
        "uint64_t nav_state_timestamp;uint32_t valid_nav_states_mask;"
        "uint32_t can_set_nav_states_mask;uint16_t failure_detector_status;"
        "uint8_t arming_state;uint8_t latest_arming_reason;uint8_t latest_disarming_reason;"
        "uint8_t nav_state_user_intention;uint8_t nav_state;uint8_t executor_in_charge;"
        "uint8_t hil_state;uint8_t vehicle_type;bool failsafe;bool failsafe_and_user_took_over;"
        "uint8_t failsafe_defer_state;bool gcs_connection_lost;"
        "uint8_t gcs_connection_lost_counter;bool high_latency_data_link_lost;bool is_vtol;"
        "bool is_vtol_tailsitter;bool in_transition_mode;bool in_transition_to_fw;"
        "uint8_t system_type;uint8_t system_id;uint8_t component_id;"
        "bool safety_button_available;bool safety_off;bool power_input_valid;"
        "bool usb_connected;bool open_drone_id_system_present;"
        "bool open_drone_id_system_healthy;bool parachute_system_present;"
        "bool parachute_system_healthy;bool avoidance_system_required;"
        "bool avoidance_system_valid;bool rc_calibration_in_progress;bool calibration_enabled;"
        "bool pre_flight_checks_pass;uint8_t[4] _padding0;"),
    'vehicle_land_detected': (
        "uint64_t timestamp;bool freefall;bool ground_contact;bool maybe_landed;bool landed;"
        "bool in_ground_effect;bool in_descend;bool has_low_throttle;bool vertical_movement;"
        "bool horizontal_movement;bool rotational_movement;"
        "bool close_to_ground_or_skipped_check;bool at_rest;uint8_t[4] _padding0;"),
    'battery_status': (
        "uint64_t timestamp;float voltage_v;float voltage_filtered_v;float current_a;"
        "float current_filtered_a;float current_average_a;float discharged_mah;float remaining;"
        "float scale;float time_remaining_s;float temperature;float[14] voltage_cell_v;"
        "float max_cell_voltage_delta;uint32_t custom_faults;float average_power;"
        "float available_energy;float full_charge_capacity_wh;float remaining_capacity_wh;"
        "float design_capacity;float nominal_voltage;uint16_t capacity;uint16_t cycle_count;"
        "uint16_t average_time_to_empty;uint16_t serial_number;uint16_t manufacture_date;"
        "uint16_t state_of_health;uint16_t max_error;uint16_t interface_error;uint16_t faults;"
        "uint16_t average_time_to_full;uint16_t over_discharge_count;bool connected;"
        "uint8_t cell_count;uint8_t source;uint8_t priority;uint8_t id;bool is_powering_off;"
        "bool is_required;uint8_t warning;uint8_t mode;uint8_t[1] _padding0;"),
    'failsafe_flags': (
        "uint64_t timestamp;uint32_t mode_req_angular_velocity;uint32_t mode_req_attitude;"
        "uint32_t mode_req_local_alt;uint32_t mode_req_local_position;"
        "uint32_t mode_req_local_position_relaxed;uint32_t mode_req_global_position;"
        "uint32_t mode_req_mission;uint32_t mode_req_offboard_signal;"
        "uint32_t mode_req_home_position;uint32_t mode_req_wind_and_flight_time_compliance;"
        "uint32_t mode_req_prevent_arming;uint32_t mode_req_manual_control;"
        "uint32_t mode_req_other;bool angular_velocity_invalid;bool attitude_invalid;"
        "bool local_altitude_invalid;bool local_position_invalid;"
        "bool local_position_invalid_relaxed;bool local_velocity_invalid;"
        "bool global_position_invalid;bool auto_mission_missing;"
        "bool offboard_control_signal_lost;bool home_position_invalid;"
        "bool manual_control_signal_lost;bool gcs_connection_lost;uint8_t battery_warning;"
        "bool battery_low_remaining_time;bool battery_unhealthy;bool geofence_breached;"
        "bool mission_failure;bool vtol_fixed_wing_system_failure;bool wind_limit_exceeded;"
        "bool flight_time_limit_exceeded;bool local_position_accuracy_low;"
        "bool fd_critical_failure;bool fd_esc_arming_failure;bool fd_imbalanced_prop;"
        "bool fd_motor_failure;uint8_t[3] _padding0;"),
    'vehicle_angular_velocity': (
        "uint64_t timestamp;uint64_t timestamp_sample;float[3] xyz;float[3] xyz_derivative;"),
    'home_position': (
        "uint64_t timestamp;double lat;double lon;float alt;float x;float y;float z;float yaw;"
        "uint32_t update_count;bool valid_alt;bool valid_hpos;bool valid_lpos;bool manual_home;"
        "uint8_t[4] _padding0;"),
    'vehicle_control_mode': (
        "uint64_t timestamp;bool flag_armed;bool flag_multicopter_position_control_enabled;"
        "bool flag_control_manual_enabled;bool flag_control_auto_enabled;"
        "bool flag_control_offboard_enabled;bool flag_control_position_enabled;"
        "bool flag_control_velocity_enabled;bool flag_control_altitude_enabled;"
        "bool flag_control_climb_rate_enabled;bool flag_control_acceleration_enabled;"
        "bool flag_control_attitude_enabled;bool flag_control_rates_enabled;"
        "bool flag_control_allocation_enabled;bool flag_control_termination_enabled;"
        "uint8_t source_id;uint8_t[1] _padding0;"),
    'actuator_armed': (
        "uint64_t timestamp;bool armed;bool prearmed;bool ready_to_arm;bool lockdown;"
        "bool manual_lockdown;bool force_failsafe;bool in_esc_calibration_mode;"
        "uint8_t[1] _padding0;"),
}
for _name in ("vehicle_attitude", "vehicle_local_position", "vehicle_global_position",
              "vehicle_angular_velocity"):
    FORMATS[f"{_name}_groundtruth"] = FORMATS[_name]

# The logging interval (us) PX4 v1.15 gives each topic in its default profile
# (src/modules/logger/logged_topics.cpp, add_topic(name, interval_ms)); 0: every update. The
# figures match the sample spacing in the v1.15.4 SITL log (250 Hz estimator and sensors).
INTERVAL_US: dict[str, int] = {
    "vehicle_attitude": 0, "vehicle_local_position": 0, "vehicle_global_position": 0,
    "vehicle_angular_velocity": 0, "sensor_combined": 0,
    "vehicle_attitude_setpoint": 50_000, "vehicle_rates_setpoint": 20_000,
    "vehicle_local_position_setpoint": 100_000, "trajectory_setpoint": 200_000,
    "actuator_motors": 100_000, "actuator_outputs": 100_000,
    "vehicle_gps_position": 100_000, "battery_status": 200_000,
    "vehicle_status": 0, "vehicle_land_detected": 0, "failsafe_flags": 0,
    "vehicle_control_mode": 0, "actuator_armed": 0, "home_position": 0,
    "vehicle_attitude_groundtruth": 0, "vehicle_local_position_groundtruth": 20_000,
    "vehicle_global_position_groundtruth": 100_000,
    "vehicle_angular_velocity_groundtruth": 0,
}

# PX4's 'I' info keys (src/modules/logger/logger.cpp, write_version): the ones a log tool
# reads to name the vehicle and the software. Values are ours.
SYS_NAME = "PX4"  # Flight Review and pyulog take a log as PX4's by it
VER_HW = "OCTO_SITL"
VER_SW_RELEASE = 0x010F04FF  # v1.15.4 release (major, minor, patch, type 0xff = release)
DATA_FORMAT = 2  # ver_data_format of PX4 v1.15's logger

# ULog 'L' levels are syslog's, as MAV_SEVERITY (0 emergency .. 7 debug).
