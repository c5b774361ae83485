# The Stanford bunny: six turntable range scans (shared/data/stanford_bunny_range_scans). Ground truth
# (bun.conf) is read only by the evaluate stage. Priors: a turn about the vertical axis (y) by the
# angle in the file name, as the turntable was set (bun045 really turned 34 degrees: 11 degrees off).
site:
  id: bunny
  name: Stanford bunny range scans
  monument: Terracotta bunny figurine (test object)
  location: Stanford Computer Graphics Laboratory, Stanford, California, USA
  crs: null
  operator: Greg Turk and Marc Levoy
  organisation: Stanford Computer Graphics Laboratory
  licence: Stanford 3D Scanning Repository terms (research use, credit the laboratory)
  description: Six organised range images (512 x 400 grid), 30k-40k points each, metres; no reflectance.
  instruments:
    scanner:
      make: Cyberware
      model: 3030MS optical triangulation scanner
      serial: null
raw_dir: $SCANFLOW_DATA/stanford_bunny_range_scans
days:
  - id: day1
    date: "1993-01-01"
    conditions: Laboratory turntable
    scans:
      - id: bun000
        scan: {file: bun000.ply, driver: ply}
        prior: {axis: [0, 1, 0], angle_deg: 0}
      - id: bun045
        scan: {file: bun045.ply, driver: ply}
        prior: {axis: [0, 1, 0], angle_deg: 45}
      - id: bun090
        scan: {file: bun090.ply, driver: ply}
        prior: {axis: [0, 1, 0], angle_deg: 90}
      - id: bun180
        scan: {file: bun180.ply, driver: ply}
        prior: {axis: [0, 1, 0], angle_deg: 180}
      - id: bun270
        scan: {file: bun270.ply, driver: ply}
        prior: {axis: [0, 1, 0], angle_deg: 270}
      - id: bun315
        scan: {file: bun315.ply, driver: ply}
        prior: {axis: [0, 1, 0], angle_deg: 315}
stages:
  icp:
    initial: prior
    initial_relative: false  # turntable angles: each view's error is its own
    max_pair_distance_m: 0.01
    normal_radius_m: 0.005
    min_overlap: 0.05
    residual: {max_range_m: 5.0, max_distance_m: 0.005}
  graph:
    voxel_m: 0.002
    tolerance_m: 0.002
    min_overlap: 0.3
  global: {voxel_m: 0.001, max_pair_distance_m: 0.002, epsilon: 1.0e-6, measurement: point_to_point}
truth:
  poses: {file: bun.conf, driver: stanford-conf}
