$schema: "https://json-schema.org/draft/2020-12/schema"
title: scanflow site configuration
description: >
  One file per site, config/sites/<site>.yaml, the only configuration a run reads. Results go to
  results/<site>/. Defaults below are filled in on load; unknown keys are rejected.
type: object
additionalProperties: false
required: [site, raw_dir, days]
properties:
  site:
    $ref: "#/$defs/site"
  raw_dir:
    type: string
    minLength: 1
    description: >
      Folder that holds the site's raw files. May start with "$SCANFLOW_DATA/" (the shared real data
      sets, default ../shared/data beside the checkout); a relative path is taken from the repository
      root. Every raw file named below is relative to it and must stay inside it.
  container_image:
    type: string
    default: "docker://ghcr.io/scanflow/scanflow-stage:0.1.0"
    pattern: "^(docker://[^\\s]+|[^\\s]+\\.sif)$"
    description: >
      The stage image every rule runs in under `snakemake --sdm apptainer`: a registry image
      ("docker://...", the published one by default) or a local apptainer image file (".sif", relative
      to the repository root or absolute; it must exist). Built from Containerfile (docs/containers.md).
      Usually given for one run: --config container_image=results/images/scanflow-stage.sif
  stop_after:
    type: string
    enum: [import, intrinsics, registration]
    description: >
      For a site that makes sense only up to one stage, the stage the run ends with (cleanly, with that
      stage's outputs as the run's targets): `import` (every scan and photo imported), `intrinsics` (the
      camera calibrated from the chessboard photos: a camera-only site with no scans), `registration`
      (the global poses). Without it the run goes to the archive deposit; a site with no scans must set it.
  earlier:
    anyOf:
      - $ref: "#/$defs/id"
      - {type: string, pattern: "\\.ya?ml$", minLength: 6, maxLength: 4096}
    description: >
      The site id of an earlier campaign of the same site (config/sites/<earlier>.yaml), or its site file
      (a path ending .yaml, relative to this file's folder; its site.id names its results): this campaign is a
      later epoch, compared with it (monitoring: stages.epoch registers it onto the earlier, stages.change
      finds what changed). The earlier campaign's results (results/<earlier>/: its global poses, imported
      scans and panoramas) are read, never recomputed: run it first. The simulated `demo-later` names `demo`.
  simulation:
    $ref: "simulation.schema.yaml"
    description: >
      A simulated campaign instead of `days`: the `simulate` rule writes raw_dir (which must be
      results/<site>/raw) and the days, scans, photos, logs and calibration captures are derived from it.
  camera:
    type: object
    additionalProperties: false
    default: {}
    description: >
      The camera on the scanner head: the chessboard of its calibration photos and captures, the
      photos for the intrinsic calibration, or calibrations given as files. (Derived on a simulated site.)
    properties:
      board:
        type: object
        additionalProperties: false
        required: [cols, rows, square_m]
        properties:
          cols: {type: integer, minimum: 3, description: Inner corners along the board's width.}
          rows: {type: integer, minimum: 3, description: Inner corners along its height.}
          square_m: {type: number, exclusiveMinimum: 0}
      intrinsic_photos: {$ref: "#/$defs/photo_source"}
      intrinsics: {$ref: "#/$defs/calibration_source", description: Given intrinsics instead of calibrating.}
      extrinsic: {$ref: "#/$defs/calibration_source", description: Given camera-scanner transform instead of calibration captures.}
  truth:
    type: object
    additionalProperties: false
    description: >
      Ground truth of a real data set (read only by the evaluate stage), e.g. the Stanford scans' bun.conf.
      A simulated site has its own (results/<site>/truth/).
    properties:
      poses:
        type: object
        additionalProperties: false
        required: [file, driver]
        properties:
          file: {$ref: "#/$defs/relative_file"}
          driver: {enum: [stanford-conf, pose-json], description: "stanford-conf: bmesh lines per scan file (the scan ids' file stems); pose-json: {scan id: 4x4 rows}."}
  robot:
    type: object
    additionalProperties: false
    required: [wheel_diameter_m, counts_per_rev, wheel_base_m]
    description: >
      The mobile platform (differential drive) for the odometry stage: d, f = 1 / counts_per_rev and B of
      SENSORS.md, and how the scanner sits on it. (Derived from `simulation.robot` on a simulated site.)
    properties:
      wheel_diameter_m: {type: number, exclusiveMinimum: 0, description: "d: wheel diameter."}
      counts_per_rev: {type: integer, minimum: 1, description: "Encoder ticks per wheel revolution (f = 1 / counts_per_rev)."}
      wheel_base_m: {type: number, exclusiveMinimum: 0, description: "B: distance between the wheels."}
      mount:
        type: object
        additionalProperties: false
        default: {}
        description: T_robot_scan, the scanner on the robot.
        properties:
          height_m: {type: number, default: 0.0, description: Scanner origin above the robot frame's origin (the floor).}
          tilt_deg: {type: number, default: 0.0, description: Tilt of the scanner about the robot's y axis.}
  days:
    type: array
    minItems: 0
    description: >
      (Derived from `simulation` on a simulated site, where it must not be given.) The campaign's days in acquisition order; the first scan of the first day is the reference scan.
    items:
      $ref: "#/$defs/day"
  stages:
    type: object
    additionalProperties: false
    default: {}
    description: Parameters of every stage, one section each, named like the stage.
    properties:
      import:
        type: object
        additionalProperties: false
        default: {}
        properties:
          range_histogram_bins:
            type: integer
            minimum: 1
            maximum: 1000
            default: 32
            description: Number of equal bins from 0 to the largest range in the import summary's range histogram.
      odometry: {$ref: "odometry.schema.yaml", default: {}}
      markers: {$ref: "markers.schema.yaml", default: {}}
      tracking: {$ref: "tracking.schema.yaml", default: {}}
      panorama: {$ref: "panorama.schema.yaml", default: {}}
      pairs: {$ref: "pairs.schema.yaml", default: {}}
      fbr: {$ref: "fbr.schema.yaml", default: {}}
      icp: {$ref: "icp.schema.yaml", default: {}}
      graph: {$ref: "graph.schema.yaml", default: {}}
      global: {$ref: "global.schema.yaml", default: {}}
      floorplan: {$ref: "floorplan.schema.yaml", default: {}}
      deposit: {$ref: "deposit.schema.yaml", default: {}}
      epoch: {$ref: "epoch.schema.yaml", default: {}}
      change: {$ref: "change.schema.yaml", default: {}}
      colour:
        type: object
        additionalProperties: false
        default: {}
        description: The occlusion-aware colouring (stages/colour.py).
        properties:
          method: {enum: [kdtree, embree], default: kdtree, description: "How the occlusion test runs: the point-to-segment test over a camera-centred angular grid of the scan's points (kdtree, 4-7 M tests/s), or Embree rays against a surface built from the scan's grid (embree, 0.5 M/s: the mesh build dominates); they agree on 99.8 % of point-photo pairs."}
          use_test: {type: boolean, default: true, description: Apply the occlusion test (false only to see what it prevents).}

$defs:
  id:
    type: string
    pattern: "^[A-Za-z0-9][A-Za-z0-9_-]*$"
    maxLength: 64
  relative_file:
    type: string
    minLength: 1
    description: A file below raw_dir, given relative to it.
  instrument:
    type: object
    additionalProperties: false
    required: [model]
    properties:
      make: {type: string}
      model: {type: string}
      serial: {type: ["string", "null"], default: null, description: Serial number (null when not recorded).}
      notes: {type: string}
  site:
    type: object
    additionalProperties: false
    required: [id, name]
    properties:
      id:
        $ref: "#/$defs/id"
        description: Must equal the config file's name without .yaml; names results/<id>/.
      name: {type: string, minLength: 1}
      monument: {type: string, default: ""}
      location: {type: string, default: "", description: Place, region, country.}
      crs:
        type: ["string", "null"]
        default: null
        description: Coordinate reference system of the site frame, as "EPSG:<code>" or WKT; null for a local frame.
      operator: {type: string, default: ""}
      organisation: {type: string, default: ""}
      licence: {type: string, default: "", description: Licence of the raw data.}
      description: {type: string, default: ""}
      instruments:
        type: object
        additionalProperties: false
        default: {}
        description: The sensors, named; a scan's `sensor` refers to one of these keys.
        properties:
          scanner: {$ref: "#/$defs/instrument"}
          camera: {$ref: "#/$defs/instrument"}
          imu: {$ref: "#/$defs/instrument"}
          wheel_encoders: {$ref: "#/$defs/instrument"}
          tracking: {$ref: "#/$defs/instrument"}
  day:
    type: object
    additionalProperties: false
    required: [id, scans]
    properties:
      id: {$ref: "#/$defs/id"}
      date: {type: string, pattern: "^[0-9]{4}-[0-9]{2}-[0-9]{2}$", description: ISO date (YYYY-MM-DD).}
      conditions: {type: string, default: "", description: Weather, light, anything that affects the data.}
      start:
        type: array
        items: {type: number}
        minItems: 3
        maxItems: 3
        description: >
          Where the robot's odometry starts that day, as known on site (the marked parking place): x, y (m)
          and yaw (deg) in the site frame. Without it, the day's odometry cannot be placed with the others.
      scans:
        type: array
        minItems: 1
        items: {$ref: "#/$defs/scan"}
      logs:
        type: object
        additionalProperties: false
        default: {}
        description: The day's sensor logs (docs/formats.md), each a file below raw_dir and its driver.
        properties:
          wheels: {$ref: "#/$defs/log_source", description: Wheel-encoder ticks (driver wheels).}
          imu: {$ref: "#/$defs/log_source", description: IMU yaw rate (driver imu).}
          stops: {$ref: "#/$defs/log_source", description: When the robot stood at each scan (driver scan-stops).}
          head_angles: {$ref: "#/$defs/log_source", description: Scanner head angle of every photo (driver head-angles).}
          tracking: {$ref: "#/$defs/log_source", description: Tracking-system poses of the sensor frame (driver tracking).}
          markers: {$ref: "#/$defs/log_source", description: Reflective markers in the tracking frame (driver markers).}
      calibration:
        type: array
        default: []
        description: Camera-scanner calibration captures of the day (not survey scans).
        items:
          type: object
          additionalProperties: false
          required: [id, scan]
          properties:
            id: {$ref: "#/$defs/id"}
            scan: {$ref: "#/$defs/scan_source"}
            photos: {$ref: "#/$defs/photo_source"}
  scan:
    type: object
    additionalProperties: false
    required: [id, scan]
    properties:
      id:
        $ref: "#/$defs/id"
        description: The scan id; names every per-scan file and the keys of every pose file.
      time: {type: string, description: Acquisition time (ISO 8601), where known.}
      sensor: {type: string, default: scanner, description: Key of site.instruments that took the scan.}
      scan: {$ref: "#/$defs/scan_source"}
      photos: {$ref: "#/$defs/photo_source"}
      pose: {$ref: "#/$defs/pose_source"}
      prior: {$ref: "#/$defs/pose_given"}
  scan_source:
    type: object
    additionalProperties: false
    required: [file, driver]
    description: The raw scan file and the driver that reads it (docs/formats.md).
    properties:
      file: {$ref: "#/$defs/relative_file"}
      driver:
        enum: [3dtk-uos, 3dtk-uosr, 3dtk-xyz, 3dtk-xyzr, e57, las, ptx, ply, ascii, pcd]
      index:
        type: integer
        minimum: 0
        description: Which scan of a multi-scan file (e57, ptx); default the first.
      columns:
        type: array
        minItems: 3
        items: {enum: [x, y, z, reflectance, red, green, blue, row, column, time, ignore]}
        description: ascii only; what each column holds.
      delimiter: {type: string, minLength: 1, maxLength: 1, description: "ascii only; default: white space."}
      skip_lines: {type: integer, minimum: 0, description: ascii only; header lines to skip.}
      scale: {type: number, exclusiveMinimum: 0, description: ascii only; factor from the file's unit to metres.}
    if: {properties: {driver: {const: ascii}}}
    then: {required: [columns]}
  photo_source:
    type: object
    additionalProperties: false
    required: [files]
    description: The photos taken at this position (camera on the scanner head), JPEG with EXIF.
    properties:
      files: {type: array, minItems: 1, items: {$ref: "#/$defs/relative_file"}}
      driver:
        enum: [jpeg-exif, image]
        default: jpeg-exif
        description: "jpeg-exif: photos from the camera with EXIF time and focal length; image: any image without EXIF (e.g. a PNG of a calibration set)."
  log_source:
    type: object
    additionalProperties: false
    required: [file, driver]
    properties:
      file: {$ref: "#/$defs/relative_file"}
      driver: {enum: [wheels, imu, scan-stops, head-angles, tracking, markers]}
  calibration_source:
    type: object
    additionalProperties: false
    required: [file, driver]
    properties:
      file: {$ref: "#/$defs/relative_file"}
      driver:
        enum: [pjlab-intrinsic, opencv-yaml, ros-camera-info, colmap-cameras, kitti-calib, pjlab-extrinsic,
               matrix-T_camera_scan, matrix-T_scan_camera]
        description: >
          docs/formats.md. Intrinsics: pjlab-intrinsic, opencv-yaml (FileStorage YAML or XML),
          ros-camera-info, colmap-cameras, kitti-calib (P2). Extrinsic: pjlab-extrinsic, kitti-calib
          (Tr_velo_to_cam, R0_rect, P2), matrix-T_camera_scan or matrix-T_scan_camera (a 4x4 text matrix
          that maps scanner to camera coordinates, or camera to scanner).
  pose_source:
    type: object
    additionalProperties: false
    required: [file, driver]
    description: A raw pose file giving the scan's prior T_site_scan.
    properties:
      file: {$ref: "#/$defs/relative_file"}
      driver: {enum: [3dtk-pose, 3dtk-frames]}
  pose_given:
    type: object
    additionalProperties: false
    description: >
      A prior T_site_scan given in the config (e.g. a turntable angle): either a row-major 4x4 matrix,
      or a rotation about an axis followed by a translation.
    oneOf:
      - required: [matrix]
      - required: [axis, angle_deg]
    properties:
      matrix:
        type: array
        minItems: 4
        maxItems: 4
        items: {type: array, minItems: 4, maxItems: 4, items: {type: number}}
      axis:
        type: array
        minItems: 3
        maxItems: 3
        items: {type: number}
      angle_deg: {type: number}
      translation_m:
        type: array
        minItems: 3
        maxItems: 3
        items: {type: number}
        description: With axis and angle_deg; default no translation.
