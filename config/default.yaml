# softarm default configuration. Every command uses these values (they are also embedded in the code,
# see controller/config/) unless --config FILE is given. Units are in the key names. A test keeps this
# file equal to the embedded defaults: change both together.
robot:
  gravity_mps2: 9.81
  links:
  - length_m: 0.3
    mass_kg: 1.0
    width_m: 0.04
  - length_m: 0.25
    mass_kg: 0.6
    width_m: 0.04
  - length_m: 0.15
    mass_kg: 0.3
    width_m: 0.04
  joint_limit_rad:
  - 1.0
  - 1.0
  - 1.0
  damping_max_nms:
  - 3.0
  - 1.2
  - 0.25
  base_xy_m:
  - 0.0
  - 0.0
  max_joint_speed_radps:
  - 20.0
  - 25.0
  - 50.0
muscles:
  r0_m: 0.007
  l0_m: 0.2
  alpha0_deg: 23.0
  k: 1.25
  eps0: 0.1
  pulley_radius_m:
  - 0.03
  - 0.02
  - 0.012
pressure:
  p_max_bar: 4.0
  pt_max_bar: 5.0
  sensor_range_bar:
  - -0.5
  - 6.0
plant:
  valve_lag_s: 0.05
  valve_dead_time_s: 0.01
  pressure_noise_bar: 0.005
  encoder_counts_per_rev: 65536
  physics_rate_hz: 2000.0
  force_plate_k_npm: 150000.0
  force_plate_c_nspm: 100.0
  seed: 1
bus:
  interface: virtual
  channel: softarm
  bitrate: 1000000
  load_budget: 0.75
  fd: false
  fd_data_bitrate: 5000000
boards:
  valve:
  - node_id: 1
    joint: 0
    safe_pressure_bar:
    - 1.5
    - 1.5
    feedback_divider: 1
  - node_id: 2
    joint: 1
    safe_pressure_bar:
    - 1.5
    - 1.5
    feedback_divider: 1
  - node_id: 3
    joint: 2
    safe_pressure_bar:
    - 1.5
    - 1.5
    feedback_divider: 1
  encoder_node_id: 10
  heartbeat_period_ms: 100.0
  heartbeat_timeout_ms: 350.0
  watchdog_timeout_ms: 50.0
  feedback_timeout_ms: 20.0
loop:
  rate_hz: 500.0
  spin_us: 200.0
  rt_priority: 80
  lock_memory: true
  overrun_fault_count: 50
  cpu_affinity: []
  degrade_overruns: 5
  degrade_window_s: 1.0
  degrade_speed_scale: 0.5
control:
  kp_nm_per_rad:
  - 60.0
  - 30.0
  - 10.0
  kd_nms_per_rad:
  - 6.0
  - 2.4
  - 0.6
  max_velocity_radps:
  - 1.0
  - 1.2
  - 1.5
  max_accel_radps2:
  - 4.0
  - 5.0
  - 6.0
  velocity_filter_hz: 40.0
  target_tolerance_rad: 0.02
  stall_timeout_s: 2.0
  cforce_leash_rad: 0.15
  cforce_damping: 5.0
  hold_on_saturation: true
  hold_no_progress_s: 0.5
  hold_resume_s: 0.3
  hold_yield_rad: 0.03
  stall_progress_rad: 0.01
zenoh:
  robot: arm1
  mode: peer
  listen: []
  connect:
  - tcp/127.0.0.1:7447
  telemetry_decimation: 10
  telemetry_queue: 256
  config_file: ''
  allow_unauthenticated: false
  gateway: process
camera:
  name: cam0
  width: 160
  height: 120
  fx_px: 140.0
  fy_px: 140.0
  cx_px: 80.0
  cy_px: 60.0
  position_m:
  - 0.0
  - 0.35
  - 1.6
  look_at_m:
  - 0.0
  - 0.35
  - 0.0
  roll_deg: 0.0
  depth_unit_m: 0.001
  rate_hz: 30.0
  latency_ms: 60.0
  noise_m: 0.003
  invalid_fraction: 0.01
  max_range_m: 4.0
  max_frame_age_ms: 1000.0
  max_clock_skew_ms: 100.0
  device_mode: ''
perception:
  enabled: true
  stale_speed_scale: 0.5
  stale_stiffness: low
  grid: 32
  eps_m: 0.03
  self_filter_pad_m: 0.02
  self_filter_lag_ms: 5.0
  stale_after_ms: 250.0
  cache_dir: ~/.cache/softarm
  obstacle_depth_m: 0.25
  invalid_fill_px: 1
  grey_policy: occupied
  bodies: true
  static_boxes: []
  background_file: ''
  background_sigma: 4.0
  body_min_px: 12
  track_gate_m: 0.3
  track_accel_mps2: 6.0
  track_max_missed: 3
  approach_sigma_max_mps: 0.25   # approach speed reported once the velocity 1-sigma is at most this (else unknown)
  background_change_s: 2.0
  fallback_human_speed_mps: 1.6
  fallback_growth_max_m: 0.5
  fallback_growth_clear_m: 0.1
  fallback_hold: true
  fallback_stiffness_pct: 50.0
  fallback_motion: stop
  fallback_contact: true
  fallback_contact_scale: 0.75
  fallback_retreat: true
  fallback_retract_m: 0.1
  fallback_clear_m: 1.0
  fallback_bend_rad: 0.0
  cpu_affinity: []
  nice: -5
  isolation: process
  monitor_rate_hz: 2.0
cforce:
  method: md
  ks: 0.6
  k: 0.5
  radius_rad: 0.35
  distance_fn: linear
  max_force_nm:
  - 40.0
  - 20.0
  - 8.0
  shift_rad: 0.05
  taper: true
  d_min_rad: 0.01
  track_gate_rad: 0.5
  approach_only: false
  normalise_cells: true
  reference_grid: 32
stiffness:
  policy: cf_vst
  constant_pct: 100.0
  min_pct: 30.0
  max_pct: 100.0
  k1: 1.0
  k2: 0.2
  gamma: 0.5
  rise_limit_pct_per_s: 0.0
safety:
  contact_detection: true
  observer_gain_per_s: 100.0
  contact_threshold_nm:
  - 4.5
  - 1.8
  - 0.3
  contact_inertia_uncertainty: 0.2
  contact_confirm_samples: 3
  observer_settle_s: 0.012
  contact_release_ratio: 0.5
  contact_limit_margin_rad: 0.03
  reaction:
  - retract
  - hold
  retract_rad: 0.1
  reaction_stiffness_pct: 30.0
  hold_escalate_s: 0.2
  resume_clear_s: 1.0
  resume_clear_m: 0.15
  ssm: false
  ssm_carry_on_mps: 0.0
  ssm_evade: false
  evade_clear_m: 0.15
  evade_min_speed_mps: 0.3
  evade_max_rad: 0.5
  yield_to_bodies: true
  yield_horizon_s: 1.0
  yield_min_speed_mps: 0.1
  yield_near_standing: true
  yield_near_moving: true
  yield_near_lead: true
  human_speed_mps: 1.6
  processing_s: 0.015
  stopping_time_s: 0.5
  stopping_distance_m: 0.17
  intrusion_m: 0.0
  sensor_uncertainty_m: 0.03
  robot_uncertainty_m: 0.01
  unknown_speed_scale: 0.5
  resume_speed_rate_per_s: 5.0
  pfl: false
  body_region: hand
  preemptive_stiffness: false
  preempt_distance_m: 0.2
  preempt_ttc_s: 0.3

flight_recorder:
  enabled: true
  dir: flight
  pre_s: 5.0
  post_s: 2.0
  max_dumps: 50
