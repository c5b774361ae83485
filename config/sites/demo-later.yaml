# demo-later: the demo site rescanned three years later (issue #20), to see what changed. The same simulated
# Roman house (the scene block is demo's, line for line: tests/simulator/test_changes.py), with four known
# changes: plaster lost on the atrium's south wall, a bulge on its north wall, the upper drum of a column
# gone and a scaffold in the cubiculum. Its own site frame, 7 scans over one day at other positions, its
# own robot start. The truth adds epoch.json, changes.json and change/<scan>.npz (docs/simulation.md).
site:
  id: demo-later
  name: Simulated Roman house, later campaign (demo-later)
  monument: Simulated domus with atrium, tablinum and cubiculum
  location: simulation (modelled on Ostia Antica, Italy)
  crs: null
  operator: scanflow simulator
  organisation: scanflow
  licence: CC0-1.0 (generated data)
  description: The demo house three years on; plaster loss, a bulge, a lost column drum and a scaffold.
  instruments:
    scanner: {make: RIEGL, model: VZ-400 (simulated), serial: S2222-SIM}
    camera: {make: Canon, model: Canon EOS 1000D (simulated), serial: C1000D-SIM}
    imu: {make: Xsens, model: MTi (simulated), serial: null}
    wheel_encoders: {make: Maxon, model: Volksbot RT 3 encoders (simulated), serial: null}
    tracking: {make: Nikon, model: iSpace (simulated), serial: null}
earlier: demo
raw_dir: results/demo-later/raw
simulation:
  seed: 2029
  scene_seed: 2026  # demo's seed: the same house, mosaics and frescos
  start_date: "2029-06-12"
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
  # This campaign's site frame, in the scene's (and demo's) frame: the survey set it up anew. Everything
  # else below (scan positions, the robot's start, the changes) is in the scene's frame, like the scene.
  site_frame: {at: [0.35, -0.2, 0.0], yaw_deg: 7}
  # u along the wall (x on south and north walls), z above the floor. The plaster loss and the bulge are
  # seen by scans of both campaigns; the drum above 3 m of the column at (5.5, 4.0) is gone; the scaffold
  # stands 0.4 m in front of the cubiculum's west wall, clear of the routes and scan positions.
  changes:
    - {type: plaster_loss, wall: atrium, side: south, centre: [1.2, 1.45], size_m: [0.8, 0.6], depth_m: 0.008}
    - {type: bulge, wall: atrium, side: north, centre: [6.75, 1.4], size_m: [1.6, 1.4], amplitude_m: 0.02}
    - {type: drum_gone, column: [5.5, 4.0], from_z: 3.0}
    - {type: scaffold, at: [0.85, 7.8], size_m: [1.8, 0.7, 2.6], yaw_deg: 90}
  scanner: {step_deg: 0.25}
  camera: {width_px: 1600, photos_per_scan: 6}
  robot:
    start: [0.9, 1.2, 40]
    slippery:
      - {x: [9.0, 12.5], y: [1.0, 2.6], slip: 0.15}
  tracking: {enabled: true}
  calibration: {captures_per_day: 3, step_deg: 0.05}
  unregistrable_pairs: []
  # As in demo: every move through a door puts a scan about 1 m from the wall on each side, in line with
  # the door (consecutive scans must overlap for sequential registration); the positions are not demo's.
  days:
    - id: day1
      scans:
        - {id: scan000, at: [2.8, 7.0, -90]}
        - {id: scan001, at: [2.8, 5.3, 180]}
        - {id: scan002, at: [1.1, 2.8, -30]}
        - {id: scan003, at: [4.1, 2.6, 60]}
        - {id: scan004, at: [6.8, 3.3, 0]}
        - {id: scan005, at: [9.4, 2.7, 180]}
        - {id: scan006, at: [11.3, 3.9, 90]}
stages:
  # as demo's (the stages know nothing of the changes)
  panorama: {projections: [equirectangular, mercator]}
  icp: {initial: fbr, max_pair_distance_m: 0.1, voxel_m: 0.05, normal_radius_m: 0.15}
  floorplan: {height_cut_m: 0.5}
