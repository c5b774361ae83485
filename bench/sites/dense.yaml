# dense: the demo's house scanned at 0.06 deg, about 10 M points a scan, as a terrestrial scanner records
# at the settings heritage teams use: the site family of the scaling benchmark (bench/scale.py, issue
# #19), which runs its first 2, 4 and 8 scans. Not one of config/sites/: generating its raw data takes
# about 20 s a scan and 1.5 GB a scan of disk. Run it whole with `make run CONFIG=bench/sites/dense.yaml`.
site:
  id: dense
  name: Simulated Roman house, dense scans
  monument: Simulated domus with atrium, tablinum and cubiculum
  location: simulation (modelled on Ostia Antica, Italy)
  crs: null
  operator: scanflow simulator
  organisation: scanflow
  licence: CC0-1.0 (generated data)
  description: Three rooms joined by doors; mosaic floors, fresco walls, columns, occluders, reflective markers.
  instruments:
    scanner: {make: RIEGL, model: VZ-400 (simulated), serial: S2222-SIM}
    camera: {make: Canon, model: Canon EOS 1000D (simulated), serial: C1000D-SIM}
    imu: {make: Xsens, model: MTi (simulated), serial: null}
    wheel_encoders: {make: Maxon, model: Volksbot RT 3 encoders (simulated), serial: null}
    tracking: {make: Nikon, model: iSpace (simulated), serial: null}
raw_dir: results/dense/raw
simulation:
  seed: 2026
  scene:
    wall_thickness_m: 0.3
    rooms:
      - {id: atrium, x: [0, 8], y: [0, 6], height_m: 4.0, ceiling: vault, floor: mosaic, walls: fresco, pilasters: true, niches: 1, columns: [[2.5, 2.0], [5.5, 2.0], [2.5, 4.0], [5.5, 4.0]]}
      - {id: tablinum, x: [8.3, 13], y: [0.5, 5.5], height_m: 3.5, ceiling: flat, floor: mosaic, walls: fresco, pilasters: true}
      - {id: cubiculum, x: [0, 5], y: [6.3, 10], height_m: 3.2, ceiling: flat, floor: mosaic, walls: fresco, niches: 1}
    doors:
      - {at: [8.15, 3.0], width_m: 1.4, height_m: 2.4}
      - {at: [2.5, 6.15], width_m: 1.2, height_m: 2.2}
    windows:
      - {at: [4.0, -0.15], z: [1.8, 3.2], width_m: 1.4}
      - {at: [10.6, 5.65], z: [1.6, 2.8], width_m: 1.2}
    occluders:
      - {type: chandelier, at: [4.0, 3.0, 3.0]}
      - {type: tripod, at: [6.8, 1.0]}
      - {type: cabinet, at: [12.2, 4.7], size: [1.2, 0.5, 1.8], yaw_deg: 0}
      - {type: statue, at: [0.8, 9.2], size: [0.5, 0.5, 1.7]}
    markers:
      - {id: M1, at: [0.0, 1.5, 2.2], normal: [1, 0, 0]}
      - {id: M2, at: [0.0, 4.6, 2.0], normal: [1, 0, 0]}
      - {id: M3, at: [1.5, 0.0, 2.5], normal: [0, 1, 0]}
      - {id: M4, at: [6.5, 6.0, 2.3], normal: [0, -1, 0]}
      - {id: M5, at: [13.0, 1.8, 2.0], normal: [-1, 0, 0]}
      - {id: M6, at: [13.0, 4.0, 2.5], normal: [-1, 0, 0]}
      - {id: M7, at: [10.5, 0.5, 2.2], normal: [0, 1, 0]}
      - {id: M8, at: [2.0, 10.0, 2.0], normal: [0, -1, 0]}
      - {id: M9, at: [5.0, 8.0, 1.9], normal: [-1, 0, 0]}
  scanner: {step_deg: 0.06}  # about 10 M points a scan (the demo's 0.25 deg: 0.58 M)
  camera: {width_px: 1600, photos_per_scan: 6}
  robot:
    start: [0.8, 5.0, 0]
    slippery:
      - {x: [9.0, 12.5], y: [1.0, 2.6], slip: 0.15}
  # No tracking system: at 0.06 deg the marker detector, tuned at the demo's 0.25 deg, finds 411-1294
  # blobs a scan (the demo: 6) and the tracking calibration's matching of them took 24 GB and was
  # killed (2026-12-24, issue #19's first dense run); the scaling benchmark measures the main chain.
  tracking: {enabled: false}
  calibration: {captures_per_day: 3, step_deg: 0.05}
  unregistrable_pairs: []
  # One day, so that any first N scans are a campaign of their own (bench/scale.py runs 2, 4 and 8):
  # every scan overlaps the one before it.
  days:
    - id: day1
      scans:
        - {id: scan000, at: [1.5, 3.0, 0]}
        - {id: scan001, at: [4.0, 3.0, 20]}
        - {id: scan002, at: [7.0, 3.0, -10]}
        - {id: scan003, at: [9.3, 3.0, 180]}
        - {id: scan004, at: [11.6, 3.2, 90]}
        - {id: scan005, at: [9.6, 2.0, 0]}
        - {id: scan006, at: [6.5, 4.6, 135]}
        - {id: scan007, at: [2.5, 5.0, 90]}
stages:
  # FBR alone gives ICP its start (no odometry: each day's parking offset is decimetres); ICP's pairs
  # stay well below the thinnest wall (0.3 m), so the two faces of a wall are never paired.
  panorama: {projections: [equirectangular, mercator]}
  icp: {initial: fbr, max_pair_distance_m: 0.1, voxel_m: 0.05, normal_radius_m: 0.15}
  # The scanner stands about 1.1 m above the floor: cut at 1.6 m to show floors, walls and columns.
  floorplan: {height_cut_m: 0.5}
