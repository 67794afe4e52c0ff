# Two depth cameras: the default frontal one and a second 26 degrees to its right, 15 cm lower
# (sim/scene/camera.py SECOND_VIEW). Each has its own precomputed index (softarm precompute builds both);
# the controller fuses them per cell (controller/perception/fusion.py): occupied if either sees it occupied,
# grey only if both hide it. Drive each with its own driver:
#   softarm camera --config config/examples/two_cameras.yaml --camera cam0 --source sim
#   softarm camera --config config/examples/two_cameras.yaml --camera cam1 --source sim
camera:
  - name: cam0
    position_m: [0.0, 0.35, 1.6]
    look_at_m: [0.0, 0.35, 0.0]
  - name: cam1
    position_m: [0.7, 0.2, 1.45]
    look_at_m: [0.0, 0.35, 0.0]
