# Default parameters of riss_kfpci_node (ROS 2 parameter-file form).
# Use: ros2 run riss_kfpci riss_kfpci_node --ros-args --params-file FILE
# Regenerate: riss_kfpci_node --dump-params > riss_kfpci/params.yaml
riss_kfpci_node:
  ros__parameters:
    # --- engine (core/config.py EngineConfig)
    # KF error model: closed_loop (default) or paper; one of: paper, closed_loop
    error_model: 'closed_loop'
    # white gyro noise per sample-rate-independent 1 s (rad/s/sqrt(Hz)); range [0.0, 1.0]
    gyro_noise_radps: 0.0008726646259971648
    # Gauss-Markov gyro bias steady-state std sigma_z (rad/s); MEMS default; range [0.0, 1.0]
    gyro_bias_std_radps: 0.0005235987755982988
    # Gauss-Markov gyro bias correlation time 1/beta_z (s); range [1.0, 1000000.0]
    gyro_bias_corr_time_s: 300.0
    # initial gyro bias uncertainty (rad/s); range [0.0, 1.0]
    gyro_bias_init_std_radps: 0.008726646259971648
    # the gyro bias change per kelvin of the IMU temperature (rad/s/K), when known (a data sheet;
    # riss_kfpci_calibrate); unset (NaN): with self_calibration, the one that earlier drives in the
    # calibration state vouch for (core.thermal); range [-0.01, 0.01]
    gyro_temperature_coefficient_radps_per_k: .nan
    # a temperature reading older than this is none: the compensation is held (s); range [0.1,
    # 3600.0]
    temperature_timeout_s: 10.0
    # paper model: Gauss-Markov std of odometer acceleration error sigma_od; range [0.0, 10.0]
    odo_accel_std_mps2: 0.1
    # paper model: correlation time 1/gamma_od (s); range [0.01, 1000000.0]
    odo_accel_corr_time_s: 10.0
    # closed-loop model: Gauss-Markov std of the odometer scale-factor error; range [0.0, 1.0]
    odo_scale_std: 0.002
    # closed-loop model: scale-factor correlation time (s); range [1.0, 10000000.0]
    odo_scale_corr_time_s: 3600.0
    # closed-loop model: initial odometer scale-factor uncertainty; range [0.0, 1.0]
    odo_scale_init_std: 0.03
    # odometer speed latency compensated by extrapolation (s); negative: it leads; range [-2.0,
    # 2.0]
    odo_lag_s: 0.0
    # added to every odometer reading above zero (m/s; negative readings: subtracted): an odometer
    # that truncates to whole units reads about half a unit low; riss_kfpci_calibrate measures it;
    # the prior of the online estimate (self_calibration); range [-2.0, 2.0]
    odo_offset_mps: 0.0
    # odometer speed noise (m/s); range [0.0, 10.0]
    speed_noise_mps: 0.15
    # closed-loop model: std of unmodelled velocity error (lag, slip) (m/s); range [0.0, 10.0]
    velocity_residual_std_mps: 0.2
    # closed-loop model: correlation time of the unmodelled velocity error (s); range [0.01,
    # 1000.0]
    velocity_residual_corr_time_s: 2.0
    # the KF covariance is propagated over this much gyro time at once (and before every update);
    # 0: at every gyro sample (s); range [0.0, 2.0]
    covariance_interval_s: 1.0
    # azimuth std before the heading is initialized from GPS velocity; range [0.0, 10.0]
    init_azimuth_std_rad: 3.141592653589793
    # GPS and odometer speed above which the azimuth is taken from GPS velocity; range [0.1, 50.0]
    heading_init_min_speed_mps: 3.0
    # the azimuth is taken from the track of the fixes once the vehicle has driven this far (with
    # or without GPS velocity; any speed) (m); range [1.0, 1000.0]
    heading_init_min_distance_m: 10.0
    # the track gives the azimuth only once its std is below this (rad); range
    # [0.0017453292519943296, 1.5707963267948966]
    heading_init_max_std_rad: 0.08726646259971647
    # without GPS velocity (none, or silent for gnss_timeout_s), a velocity from two fixes at least
    # this far apart along the way (m); range [0.5, 1000.0]
    fix_velocity_min_distance_m: 5.0
    # the two fixes of a velocity from fixes are at most this far apart in time (s); range [0.1,
    # 60.0]
    fix_velocity_max_baseline_s: 5.0
    # IMU roll in the vehicle frame (static transform base_link <- imu, deg); NaN (all three):
    # unknown, learnt from gravity in linear_acceleration, else z up; range [-180.0, 180.0]
    imu_mount_roll_deg: .nan
    # IMU pitch in the vehicle frame (deg); NaN: see imu_mount_roll_deg; range [-90.0, 90.0]
    imu_mount_pitch_deg: .nan
    # IMU yaw in the vehicle frame (deg; does not change the yaw rate); NaN: see
    # imu_mount_roll_deg; range [-180.0, 180.0]
    imu_mount_yaw_deg: .nan
    # an odometer that never reads negative (OBD-II) is unsigned: tell reversing from the GPS
    # velocity, and in outages from the accelerometer at each pull-away (core.direction; needs
    # linear_acceleration)
    detect_reversing: true
    # when the odometer falls to zero (OBD-II reads 0 under a few km/h) and the stop test sees no
    # stop, carry the speed on from the forward force of the accelerometer, within the cut-off,
    # until a stop (core.direction; needs linear_acceleration)
    estimate_creep_speed: true
    # learn the odometer lag and offset, the gyro noise (from stops), the gyro bias std the GPS
    # courses allow (tightening only) and the GPS noise scale (from the innovations) while driving,
    # the values above as the prior
    self_calibration: true
    # with self_calibration false: learn the odometer lag (and its drift: clocks that run apart)
    # online all the same, odo_lag_s as the prior; riss_kfpci_calibrate sets it when the lag drifts
    learn_odo_lag: false
    # lower bound of the GPS position std (m); range [0.01, 1000.0]
    gnss_position_std_floor_m: 1.0
    # GPS position std when the receiver gives no covariance (m); range [0.01, 1000.0]
    gnss_position_std_default_m: 3.0
    # lower bound of the GPS velocity std (m/s); range [0.001, 100.0]
    gnss_velocity_std_floor_mps: 0.1
    # GPS velocity std when none is reported (m/s); range [0.001, 100.0]
    gnss_velocity_std_default_mps: 0.1
    # chi-square gate: probability that a consistent measurement passes; range [0.5, 0.999999999]
    gnss_gate_probability: 0.9999
    # no valid GPS for this long -> outage mode (s); range [0.1, 60.0]
    gnss_timeout_s: 1.5
    # consecutive gated fixes that agree with each other re-anchor the position (longer than a
    # multipath jump); range [2, 1000]
    gnss_reanchor_count: 10
    # after an outage, this many consecutive fixes must agree with each other before they move the
    # filter (1: the first is used at once); range [1, 60]
    gnss_return_agreeing_fixes: 3
    # GPS measurements older than the filter time by more than this are dropped (s); range [0.0,
    # 5.0]
    gnss_max_latency_s: 0.5
    # one GPS fix and one velocity per this interval are used; those closer to the last used are
    # skipped (a 5-10 Hz receiver: its errors are correlated over tens of seconds, its extra fixes
    # add overconfidence, and the checks count epochs of about 1 s); 0: every one (s); range [0.0,
    # 10.0]
    gnss_update_interval_s: 1.0
    # the GPS stamps are this much later than the instant they measure (s; a driver that stamps on
    # receipt: its latency), subtracted from them; negative: earlier; range [-1.0, 2.0]
    gnss_stamp_delay_s: 0.0
    # the IMU stamps are this much later than the instant its rates measure (s; a filtered or CAN
    # yaw rate, a driver that stamps on receipt), subtracted from them before the inputs are put in
    # stamp order; negative: earlier; range [-1.0, 1.0]
    imu_stamp_delay_s: 0.0
    # the GPS antenna lies this far ahead of the vehicle frame (m; base_link, the rear axle of a
    # car, where the velocity points along the heading): fixes and velocities are moved to the
    # vehicle frame (in turns the antenna moves sideways by yaw rate x this); range [-20.0, 20.0]
    gnss_antenna_forward_m: 0.0
    # the GPS antenna lies this far left of the vehicle frame (m); range [-20.0, 20.0]
    gnss_antenna_left_m: 0.0
    # odometer must read still (zero, or a jitter of a few cm/s) this long before the car counts as
    # stopped (s); range [0.0, 60.0]
    stop_min_duration_s: 2.0
    # the stop test looks at the gyro rate over this window: its mean and spread (s); range [0.1,
    # 10.0]
    stop_window_s: 1.0
    # a window whose mean rate or spread lies beyond this many sigma of the at-rest noise and the
    # bias uncertainty is not a stop; range [1.0, 10.0]
    stop_test_sigmas: 3.0
    # a window mean rate (bias compensated) above this is never a stop, whatever the bias
    # uncertainty (rad/s); range [0.0, 1.0]
    stop_gyro_rate_max_radps: 0.03490658503988659
    # GPS speed above which the car is not stopped (m/s); range [0.0, 10.0]
    stop_gnss_speed_max_mps: 0.3
    # noise of one zero-angular-rate update, per gyro sample (rad/s); range [1e-09, 1.0]
    zaru_std_radps: 0.00034906585039886593
    # no odometer speed for this long: speed held at zero-order, diagnostic raised (s); range [0.1,
    # 60.0]
    speed_timeout_s: 3.0
    # a gyro stamp this far behind the filter time (a bag loop, a clock step) restarts the
    # navigation from the next fixes once the next gyro stamp follows it (one alone is dropped:
    # gyro_stamp_glitch); the sensor errors learned are kept (s); range [0.01, 1000000.0]
    time_jump_back_s: 1.0
    # a gyro stamp this far ahead of the filter time (a paused bag, a clock step) restarts the
    # navigation from the next fixes once the next gyro stamp follows it; the sensor errors learned
    # are kept (s); range [1.0, 1000000.0]
    time_jump_forward_s: 10.0
    # gyro readings beyond this magnitude are rejected (rad/s); range [0.1, 100.0]
    max_gyro_rate_radps: 10.0
    # odometer readings beyond this are rejected (m/s); range [1.0, 300.0]
    max_speed_mps: 90.0
    # negative odometer readings are reversing down to minus this; beyond, a sign or unit error,
    # rejected (m/s; 0: no reversing); range [0.0, 300.0]
    max_reverse_speed_mps: 20.0
    # a longer gap between gyro samples is reported (gyro_gap) and the heading uncertainty grows
    # with it (s); range [0.01, 60.0]
    max_gyro_gap_s: 1.0
    # PCI formulation: physical or rate (gated), paper or paper_feed_forward (eqs. 11-13, not
    # gated); see core.training; one of: paper, paper_feed_forward, rate, physical
    pci_input: 'physical'
    # PCI linear element memory R (GPS epochs); range [0, 100]
    pci_memory_length: 8
    # PCI static polynomial degree D; range [1, 12]
    pci_polynomial_degree: 3
    # most PCI cascades per model (fewer are chosen on held-out data; more fit the noise of a 30
    # min window); range [1, 200]
    pci_max_cascades: 3
    # train a new model every this much GPS time (s); range [1.0, 100000.0]
    pci_train_interval_s: 120.0
    # training window: the most recent GPS epochs kept (s); range [60.0, 100000.0]
    pci_window_s: 1800.0
    # GPS epochs needed before the first training (s); range [20.0, 100000.0]
    pci_min_train_s: 450.0
    # newest fraction of the window held out to score the model; range [0.05, 0.9]
    pci_holdout_fraction: 0.3
    # length of the held-out shadow outages that score a model (s): the longest outage it must not
    # make worse (with 60 s shadows, models that passed made 120 s outages of a simulated MEMS
    # drive 2x worse); rate does better with 60; range [5.0, 1000.0]
    pci_shadow_length_s: 120.0
    # a rate model is used only if it cut the held-out shadow cross-track SSE by this fraction
    # (physical: its held-out errors made must be predicted, core.training); range [0.0, 1.0]
    pci_min_score: 0.3
    # nor if it made one held-out shadow outage in ten (or more) this many times worse (max error);
    # range [1.0, 100.0]
    pci_max_shadow_ratio: 1.5
    # the largest fraction of the correction of a rate or physical model applied (its gain is the
    # least-squares scale on the held-out shadows, or of the held-out errors made for physical, at
    # most this): where the structured error had offset the bias drift, a full correction doubles
    # single outages; range [0.05, 1.0]
    pci_max_gain: 0.5
    # bound of the model's gyro error, as a fraction of the turn rate; range [0.0, 1.0]
    pci_max_rate_error_fraction: 0.1
    # physical: the bound adds this much gyro error per m/s^2 of forward acceleration (rad/s per
    # m/s^2; 0.5 deg/s/g, 5 times a MEMS g-sensitivity); range [0.0, 1.0]
    pci_max_accel_error_radps_per_mps2: 0.000889870267621629
    # physical: also use the part of the model even in the rate (the same error for a left and a
    # right turn): a gyro with a strong rate nonlinearity (k w^2) needs it; off, as on the real
    # drive that part was not the gyro error (the reference shows none of it) and made single
    # outages 3.5x worse
    pci_even_rate_part: false
    # bound of the accumulated PCI azimuth correction in one outage (rad); range [0.0,
    # 3.141592653589793]
    pci_max_total_correction_rad: 0.08726646259971647
    # seed of the PCI random candidates; range [0, 2147483648]
    pci_seed: 0
    # --- node
    # what drives the solution in GPS outages: kf (KF prediction), kfpci (PCI azimuth correction,
    # paper Fig. 4) or dr (raw dead reckoning); one of: dr, kf, kfpci
    method: 'kf'
    # sensor_msgs/Imu input (angular_velocity about the vehicle up, see imu_mount_roll_deg;
    # linear_acceleration tells the mount); relative names follow the namespace; read-only after
    # start
    imu_topic: 'imu/data'
    # forward speed input (linear.x, m/s; negative reversing); read-only after start
    speed_topic: 'vehicle/speed'
    # message type of speed_topic; one of: TwistStamped, TwistWithCovarianceStamped, Odometry;
    # read-only after start
    speed_msg_type: 'TwistStamped'
    # sensor_msgs/NavSatFix GPS position input; read-only after start
    gps_fix_topic: 'gps/fix'
    # GPS velocity input (linear.x east, .y north); optional: without it (or while it is silent)
    # heading and velocity come from the fixes; read-only after start
    gps_vel_topic: 'gps/vel'
    # message type of gps_vel_topic; one of: TwistWithCovarianceStamped, TwistStamped; read-only
    # after start
    gps_vel_msg_type: 'TwistWithCovarianceStamped'
    # sensor_msgs/Temperature of the IMU (deg C); optional: while it comes in the gyro's bias is
    # compensated for it (gyro_temperature_coefficient_radps_per_k); read-only after start
    temperature_topic: 'imu/temperature'
    # nav_msgs/Odometry output (local ENU around the datum); read-only after start
    odometry_topic: 'riss_kfpci/odometry'
    # sensor_msgs/NavSatFix output; read-only after start
    fix_topic: 'riss_kfpci/fix'
    # frame of the odometry pose (REP-105 map)
    frame_id: 'map'
    # vehicle frame: odometry child frame and NavSatFix frame; the IMU mount is looked up in TF as
    # child_frame_id <- the IMU frame
    child_frame_id: 'base_link'
    # broadcast the solution on /tf: frame_id -> child_frame_id, or frame_id -> odom_frame_id when
    # that is set (needs tf2_ros: a ROS install)
    publish_tf: false
    # odometry frame of a stack whose wheel odometry publishes odom -> child_frame_id: publish_tf
    # then gives map -> odom; empty: map -> base_link
    odom_frame_id: ''
    # latitude of the ENU datum (deg); NaN: the first solution (first valid fix); range [-90.0,
    # 90.0]; read-only after start
    datum_lat_deg: .nan
    # longitude of the ENU datum (deg); NaN: the first solution (first valid fix); range [-180.0,
    # 180.0]; read-only after start
    datum_lon_deg: .nan
    # altitude of the ENU datum (m); NaN: the altitude of the first solution; read-only after start
    datum_alt_m: .nan
    # period of /diagnostics on the node clock (s); range [0.05, 60.0]
    diagnostics_period_s: 1.0
    # IMU stamp rate above which /diagnostics warns imu_rate_high (Hz); range [1.0, 100000.0]
    max_imu_rate_hz: 500.0
    # queue depth of the input subscriptions; range [1, 100000]; read-only after start
    input_queue_depth: 1000
    # inputs are processed in stamp order this far behind the newest gyro stamp (s): 0 processes
    # each gyro sample at once; a window makes the order immune to arrival jitter of that size at
    # the price of that much output latency; range [0.0, 5.0]; read-only after start
    reorder_window_s: 0.0
    # QoS of the input subscriptions: best_effort (sensor data, matches any publisher) or reliable
    # (lossless, needs reliable publishers, e.g. a bag player); one of: best_effort, reliable;
    # read-only after start
    input_reliability: 'best_effort'
    # file for ~/save_pci_model and ~/load_pci_model (loaded at start-up when it exists and method
    # is kfpci)
    pci_model_path: ''
    # file of the engine's self-calibration (JSON: odometer lag, gyro noise, GPS noise scales):
    # loaded at start-up when it exists, saved at shutdown, so a restart does not learn from zero
    calibration_path: ''
