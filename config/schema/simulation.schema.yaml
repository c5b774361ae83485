$schema: "https://json-schema.org/draft/2020-12/schema"
title: scanflow simulated campaign (the `simulation` block of a site config)
description: >
  A deterministic simulated robotic campaign (simulator). The `simulate` rule writes raw sensor files
  to results/<site>/raw/ and ground truth to results/<site>/truth/; the site's days, scans, photos,
  logs and calibration captures are derived from this block (docs/simulation.md).
type: object
additionalProperties: false
required: [seed, scene, days]
properties:
  seed: {type: integer, minimum: 0, description: Seeds every random draw of the simulation.}
  scene_seed: {type: integer, minimum: 0, description: "Seeds the scene's layout and textures (niches, mosaic motifs, fresco panels) instead of `seed`: a later campaign of a site keeps its earlier campaign's scene (demo-later: demo's seed) while its own draws (noise, robot, camera) come from `seed`."}
  start_date: {type: string, pattern: "^[0-9]{4}-[0-9]{2}-[0-9]{2}$", default: "2026-05-04", description: Date of the first day; each further day is the next calendar day.}
  start_time: {type: string, pattern: "^[0-9]{2}:[0-9]{2}:[0-9]{2}$", default: "09:00:00", description: Local time the robot starts each day.}
  site_frame:
    type: object
    additionalProperties: false
    description: >
      Where this campaign's site frame sits in the scene's (world) frame: a shift and a turn about z.
      The scene, the scan positions (`days[].scans[].at`), the robot's start and the slippery floors stay
      in the scene's frame; the truth that is in the site frame (poses.json, paths/, calibration.json,
      tracking.json) is written in this one (T_site_x = inv(T_world_site) T_world_x). A later campaign sets
      up its own site frame; without this key the site frame is the scene's.
    properties:
      at: {type: array, items: {type: number}, minItems: 3, maxItems: 3, description: "Origin of the site frame in the scene's frame: x, y, z (m); default 0 0 0."}
      yaw_deg: {type: number, description: "Its x axis turned this far counter-clockwise about z from the scene's; default 0."}
  changes:
    type: array
    description: >
      A later epoch of the site (simulator/changes.py): changes applied to the scene, which without them is
      the earlier epoch. Heights z are above the floor of the wall's room; u is the scene coordinate along
      the wall (x on south and north walls, y on west and east walls). With this key (even empty) the truth
      adds epoch.json, changes.json and change/<scan>.npz (docs/simulation.md).
    items:
      type: object
      additionalProperties: false
      required: [type]
      properties:
        type:
          enum: [plaster_loss, bulge, drum_gone, scaffold]
          description: "plaster_loss: a rectangle of a wall face recessed by depth_m (bare mortar); bulge: the wall face pushed towards the room by amplitude_m cos^2(pi u / w) cos^2(pi v / h); drum_gone: a column ends at from_z; scaffold: tubes and planks standing in a room."
        wall: {type: string, description: "plaster_loss, bulge: the id of the room whose wall face changes."}
        side: {enum: [south, north, west, east], description: "plaster_loss, bulge: which of the room's walls (south: its lowest y)."}
        centre: {type: array, items: {type: number}, minItems: 2, maxItems: 2, description: "plaster_loss, bulge: the rectangle's centre: u along the wall, z above the floor (m)."}
        size_m:
          type: array
          items: {type: number, exclusiveMinimum: 0}
          minItems: 2
          maxItems: 3
          description: "plaster_loss, bulge: width and height of the rectangle [w, h]; scaffold: length, depth and height [w, d, h]."
        depth_m: {type: number, exclusiveMinimum: 0, maximum: 0.1, description: "plaster_loss: how deep the plaster is lost (m)."}
        amplitude_m: {type: number, exclusiveMinimum: 0, maximum: 0.1, description: "bulge: its height at the centre (m)."}
        column: {$ref: "#/$defs/xy", description: "drum_gone: the column's position [x, y] as in the scene's rooms."}
        from_z: {type: number, description: "drum_gone: the column ends at this height; the drum above, up to the column's old top, is gone."}
        at: {$ref: "#/$defs/xy", description: "scaffold: the centre of its footprint [x, y]."}
        yaw_deg: {type: number, description: "scaffold: its length turned this far from the x axis (default 0)."}
      allOf:
        - if: {properties: {type: {const: plaster_loss}}, required: [type]}
          then:
            required: [wall, side, centre, size_m, depth_m]
            propertyNames: {enum: [type, wall, side, centre, size_m, depth_m]}
            properties: {size_m: {maxItems: 2}}
        - if: {properties: {type: {const: bulge}}, required: [type]}
          then:
            required: [wall, side, centre, size_m, amplitude_m]
            propertyNames: {enum: [type, wall, side, centre, size_m, amplitude_m]}
            properties: {size_m: {maxItems: 2}}
        - if: {properties: {type: {const: drum_gone}}, required: [type]}
          then:
            required: [column, from_z]
            propertyNames: {enum: [type, column, from_z]}
        - if: {properties: {type: {const: scaffold}}, required: [type]}
          then:
            required: [at, size_m]
            propertyNames: {enum: [type, at, size_m, yaw_deg]}
            properties: {size_m: {minItems: 3}}
  unregistrable_pairs:
    type: array
    default: []
    items: {type: array, minItems: 2, maxItems: 2, items: {type: string}}
    description: Scan pairs the scenario is built not to be registrable (e.g. two outdoor scans 50 m apart); written to truth/scenario.json.
  scene: {$ref: "#/$defs/scene"}
  scanner:
    type: object
    additionalProperties: false
    default: {}
    properties:
      step_deg: {type: number, exclusiveMinimum: 0, maximum: 5, default: 0.25, description: Angular step in azimuth and elevation.}
      elevation_deg: {type: array, items: {type: number}, minItems: 2, maxItems: 2, default: [-40, 60]}
      range_noise_m: {type: number, minimum: 0, default: 0.003}
      min_range_m: {type: number, minimum: 0, default: 0.5}
      max_range_m: {type: number, exclusiveMinimum: 0, default: 80}
      reflectance_noise: {type: number, minimum: 0, default: 0.01}
      make: {type: string, default: RIEGL}
      model: {type: string, default: VZ-400 (simulated)}
      serial: {type: string, default: S2222-SIM}
  mount:
    type: object
    additionalProperties: false
    default: {}
    description: The scanner on the robot.
    properties:
      height_m: {type: number, default: 1.1, description: Scanner origin above the floor.}
      tilt_deg: {type: number, default: 0, description: Tilt of the scanner about the robot's y axis (the Residence mount).}
  camera:
    type: object
    additionalProperties: false
    default: {}
    properties:
      width_px: {type: integer, minimum: 64, maximum: 8000, default: 1600}
      focal_mm: {type: number, exclusiveMinimum: 0, default: 18}
      sensor_width_mm: {type: number, exclusiveMinimum: 0, default: 22.2}
      sensor_height_mm: {type: number, exclusiveMinimum: 0, default: 14.8, description: With the width gives the image height.}
      dist: {type: array, items: {type: number}, minItems: 5, maxItems: 5, default: [-0.12, 0.08, 0.0005, -0.0003, -0.01], description: "k1, k2, p1, p2, k3 (OpenCV)."}
      photos_per_scan: {type: integer, minimum: 1, maximum: 36, default: 6}
      remount_jitter_m: {type: number, minimum: 0, default: 0.005, description: "Camera remounted every morning, so the extrinsic changes per day."}
      remount_jitter_deg: {type: number, minimum: 0, default: 0.3}
  robot:
    type: object
    additionalProperties: false
    default: {}
    properties:
      start: {type: array, items: {type: number}, minItems: 3, maxItems: 3, description: "Nominal start pose of every day: x, y (m), yaw (deg); default the first scan's position."}
      start_jitter_m: {type: number, minimum: 0, default: 0.3}
      start_jitter_deg: {type: number, minimum: 0, default: 5}
      wheel_diameter_m: {type: number, exclusiveMinimum: 0, default: 0.26}
      counts_per_rev: {type: integer, minimum: 1, default: 4096, description: Encoder ticks per wheel revolution (f = 1 / counts_per_rev).}
      wheel_base_m: {type: number, exclusiveMinimum: 0, default: 0.48}
      speed_m_s: {type: number, exclusiveMinimum: 0, default: 0.5}
      stop_s: {type: number, exclusiveMinimum: 0, default: 60}
      slippery:
        type: array
        default: []
        items:
          type: object
          additionalProperties: false
          required: [x, y]
          properties:
            x: {type: array, items: {type: number}, minItems: 2, maxItems: 2}
            y: {type: array, items: {type: number}, minItems: 2, maxItems: 2}
            slip: {type: number, minimum: 0, maximum: 1, default: 0.15}
  tracking:
    type: object
    additionalProperties: false
    default: {}
    properties:
      enabled: {type: boolean, default: false}
      noise_m: {type: number, minimum: 0, default: 0.0005}
      noise_deg: {type: number, minimum: 0, default: 0.01}
      reflection_gain: {type: number, minimum: 0, default: 20}
      multipath_m: {type: number, minimum: 0, default: 0.0, description: "Sigma per axis (per unit reflection sum) of a bias constant over each stop: reflections from windows and chandeliers that a standing sensor sees all the time."}
      multipath_deg: {type: number, minimum: 0, default: 0.0}
  calibration:
    type: object
    additionalProperties: false
    default: {}
    properties:
      captures_per_day: {type: integer, minimum: 0, maximum: 20, default: 3}
      intrinsic_photos: {type: integer, minimum: 0, maximum: 60, default: 12, description: "Photos of the board held close to the camera at many places in the image, for the intrinsic calibration (day 1, before the captures)."}
      board_cols: {type: integer, minimum: 3, default: 9, description: Inner corners along the board's width.}
      board_rows: {type: integer, minimum: 3, default: 6}
      square_m: {type: number, exclusiveMinimum: 0, default: 0.08}
      distance_m: {type: array, items: {type: number}, minItems: 2, maxItems: 2, default: [2.0, 3.2], description: Range of board distances from the scanner.}
      step_deg: {type: number, exclusiveMinimum: 0, default: 0.05, description: Angular step of the fine scan of the board's surroundings.}
      window_deg: {type: number, exclusiveMinimum: 0, default: 30, description: Width and height of that fine scan's window.}
  days:
    type: array
    minItems: 1
    items:
      type: object
      additionalProperties: false
      required: [id, scans]
      properties:
        id: {type: string, pattern: "^[A-Za-z0-9][A-Za-z0-9_-]*$"}
        scans:
          type: array
          minItems: 1
          items:
            type: object
            additionalProperties: false
            required: [id, at]
            properties:
              id: {type: string, pattern: "^[A-Za-z0-9][A-Za-z0-9_-]*$"}
              at: {type: array, items: {type: number}, minItems: 3, maxItems: 3, description: "x, y (m), yaw (deg) of the robot at the scan."}

$defs:
  xy: {type: array, items: {type: number}, minItems: 2, maxItems: 2}
  range: {type: array, items: {type: number}, minItems: 2, maxItems: 2}
  scene:
    type: object
    additionalProperties: false
    required: [rooms]
    description: The interior, built by simulator/scene.py (docs/simulation.md).
    properties:
      wall_thickness_m: {type: number, exclusiveMinimum: 0, default: 0.3}
      rooms:
        type: array
        minItems: 1
        items:
          type: object
          additionalProperties: false
          required: [id, x, y]
          properties:
            id: {type: string}
            x: {$ref: "#/$defs/range"}
            y: {$ref: "#/$defs/range"}
            floor_z: {type: number}
            height_m: {type: number, exclusiveMinimum: 0}
            ceiling: {enum: [flat, vault, none]}
            floor: {enum: [mosaic, plain, gravel]}
            walls: {enum: [fresco, plaster, stone]}
            outdoor: {type: boolean}
            wall_thickness_m: {type: number, exclusiveMinimum: 0}
            pilasters: {type: boolean}
            niches: {type: integer, minimum: 0}
            margin_m: {type: number, minimum: 0}
            columns: {type: array, items: {$ref: "#/$defs/xy"}}
      doors:
        type: array
        items:
          type: object
          additionalProperties: false
          required: [at]
          properties:
            at: {$ref: "#/$defs/xy"}
            width_m: {type: number, exclusiveMinimum: 0}
            height_m: {type: number, exclusiveMinimum: 0}
      windows:
        type: array
        items:
          type: object
          additionalProperties: false
          required: [at]
          properties:
            at: {$ref: "#/$defs/xy"}
            z: {$ref: "#/$defs/range"}
            width_m: {type: number, exclusiveMinimum: 0}
      occluders:
        type: array
        items:
          type: object
          additionalProperties: false
          required: [type, at]
          properties:
            type: {enum: [tripod, chandelier, cabinet, statue]}
            at: {type: array, items: {type: number}, minItems: 2, maxItems: 3}
            size: {type: array, items: {type: number}, minItems: 3, maxItems: 3}
            yaw_deg: {type: number}
      markers:
        type: array
        items:
          type: object
          additionalProperties: false
          required: [id, at, normal]
          properties:
            id: {type: string}
            at: {type: array, items: {type: number}, minItems: 3, maxItems: 3}
            normal: {type: array, items: {type: number}, minItems: 3, maxItems: 3}
            radius_m: {type: number, exclusiveMinimum: 0}
