# 3DTK's three example scans (shared/data/3dtk_dat): a mobile robot's 3D scans with odometry poses.
site:
  id: 3dtk-dat
  name: 3DTK example scans (Osnabrueck robot campaign)
  monument: University building corridor (3DTK bundled example "dat")
  location: Osnabrueck, Germany
  crs: null
  operator: 3DTK authors (University of Osnabrueck / Wuerzburg)
  organisation: 3DTK - The 3D Toolkit
  licence: GPLv3 (3DTK repository)
  description: Three real scans, 81,360 points each, with odometry poses; no reflectance or colour.
  instruments:
    scanner:
      make: SICK
      model: LMS 2D scanner on a rotating unit (Kurt3D robot)
      serial: null
raw_dir: $SCANFLOW_DATA/3dtk_dat
days:
  - id: day1
    scans:
      - id: scan000
        scan: {file: scan000.3d, driver: 3dtk-uos}
        pose: {file: scan000.pose, driver: 3dtk-pose}
      - id: scan001
        scan: {file: scan001.3d, driver: 3dtk-uos}
        pose: {file: scan001.pose, driver: 3dtk-pose}
      - id: scan002
        scan: {file: scan002.3d, driver: 3dtk-uos}
        pose: {file: scan002.pose, driver: 3dtk-pose}
stages:
  # 3DTK's run A set-up (shared/data/3dtk_dat/REFERENCE_slam6d.md): odometry priors, 5 m maximum range,
  # 25 cm maximum pair distance; point-to-plane on 3 cm voxels (3.53 / 3.78 cm overlap residual
  # against run A's 3.49 / 5.24 cm, in about a third of the full-resolution time).
  icp:
    initial: prior
    method: point_to_plane
    max_range_m: 5.0
    max_pair_distance_m: 0.25
    voxel_m: 0.03
    normal_radius_m: 0.25
    normal_max_nn: 20
    compare_with:
      name: 3DTK slam6d run A
      poses:
        scan000: [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]
        scan001: [[0.999261, -0.009663, -0.037206, 1.5444], [0.009276, 0.999901, -0.010560, 0.0444], [0.037304, 0.010207, 0.999252, -0.1479], [0, 0, 0, 1]]
        scan002: [[0.998852, -0.013937, -0.045826, 3.3563], [0.013591, 0.999877, -0.007859, 0.0273], [0.045930, 0.007227, 0.998919, -0.1400], [0, 0, 0, 1]]
