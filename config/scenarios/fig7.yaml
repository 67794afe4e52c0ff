# Paper Fig. 7: point-to-point task in a 2-D C-space with a static ellipse C-obstacle off the straight line.
name: fig7
start: [-0.8, -0.55]
target: [0.8, 0.55]
limits_rad: [1.0, 1.0]
grid: 80
dt_s: 0.002
duration_s: 15.0
update_period_s: 0.1
target_tolerance: 0.02
safe_distance: 0.05
mobility: {max_velocity: 0.5, max_accel: 3.0, kp: 2.0, kv: 6.0}
obstacle: {centre: [0.05, -0.05], semi_axes: [0.28, 0.14], angle_deg: 20.0, velocity: [0.0, 0.0]}
cforce: {taper: false, ks: 0.01, k: 0.5, radius_rad: 0.3, distance_fn: linear, d_min_rad: 0.01, max_force: 20.0}
methods:
  rs: {}
  cog: {k: 0.5}
  rel: {k: 0.5}
  md: {k: 0.5}
  pd: {k: 0.05}
