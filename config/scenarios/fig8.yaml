# Paper Fig. 8: a fast C-obstacle crossing the straight start-target path on a collision course: it passes
# (0, 0) at t = 1.7 s, where the free point would be then. The algorithm sees it every update_period_s.
name: fig8
start: [-0.8, 0.0]
target: [0.8, 0.0]
limits_rad: [1.0, 1.0]
grid: 80
dt_s: 0.002
duration_s: 10.0
update_period_s: 0.1
target_tolerance: 0.02
safe_distance: 0.02
mobility: {max_velocity: 0.5, max_accel: 4.0, kp: 2.0, kv: 6.0}
obstacle: {centre: [0.0, 1.7], semi_axes: [0.2, 0.12], angle_deg: -90.0, velocity: [0.0, -1.0]}
cforce: {taper: false, ks: 0.00667, radius_rad: 0.45, distance_fn: linear, d_min_rad: 0.01, max_force: 20.0,
         approach_only: true}
methods:
  rs: {}
  cog: {k: 6.0}
  rel: {k: 6.0}
  md: {k: 6.0}
  pd: {k: 0.3}
sweep: {update_periods_s: [0.02, 0.05, 0.1, 0.15, 0.2], speed_hi: 3.0, iterations: 7, method: rs, meet_time_s: 1.7}
