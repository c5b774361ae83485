$schema: "https://json-schema.org/draft/2020-12/schema"
title: stages.icp
description: Sequential ICP, scan n against scan n-1 (stages/icp.py, scanflow/icp.py on Open3D).
type: object
additionalProperties: false
properties:
  enabled: {type: boolean, default: true, description: "Register the scans (ICP and the global optimisation); false for a set of unrelated scans."}
  initial: {enum: [prior, odometry, tracking, fbr], default: prior, description: "Pose source the pairs start from."}
  fallback:
    type: array
    default: []
    items: {enum: [prior, odometry, tracking]}
    description: "Pose sources, in order, that start a pair the initial source cannot (a scan it did not place: FBR fails on plain plaster and floors), with the coarse-to-fine schedule below."
  fallback_schedule_m:
    type: array
    default: [0.5, 0.25]
    items: {type: number, exclusiveMinimum: 0}
    description: "Pair distances of the ICP passes before the final one (max_pair_distance_m) for a pair started from a fallback source (odometry is decimetres off after a slippery floor)."
  reconnect_candidates: {type: integer, minimum: 0, default: 3, description: "With a fallback source: a scan no pair placed is matched to this many of its nearest placed scans (by the fallback poses), coarse to fine; the first registration places it."}
  initial_relative: {type: boolean, default: true, description: "true: a pair starts from the initial source's relative pose (the previous scan's correction carries over, as in 3DTK); false: the new scan starts at its own initial pose next to the registered previous one (priors that do not accumulate errors, like turntable angles)."}
  method: {enum: [point_to_plane, point_to_point], default: point_to_plane, description: "Point-to-plane converged closer on the 3DTK scans (3.45/3.68 cm against 3.41/4.11 cm overlap residual)."}
  max_pair_distance_m: {type: number, exclusiveMinimum: 0, default: 0.25, description: "Closest-point pairs farther apart are dropped. After FBR keep it below the thinnest wall, or ICP pulls the two faces of a wall together."}
  max_range_m: {type: [number, "null"], exclusiveMinimum: 0, default: null, description: Points farther from their scanner are not used (null for all).}
  min_range_m: {type: number, minimum: 0, default: 0.0}
  voxel_m: {type: [number, "null"], exclusiveMinimum: 0, default: null, description: Voxel reduction before matching (null for full resolution).}
  max_iterations: {type: integer, minimum: 1, default: 100}
  epsilon: {type: number, exclusiveMinimum: 0, default: 1.0e-6, description: Relative change of overlap and RMS that ends the iterations.}
  normal_radius_m: {type: number, exclusiveMinimum: 0, default: 0.15, description: "point_to_plane: normals from the neighbours within this radius."}
  normal_max_nn: {type: integer, minimum: 3, default: 30}
  min_points: {type: integer, minimum: 3, default: 100, description: A pair with fewer points after range cut and reduction fails.}
  min_overlap: {type: number, minimum: 0, maximum: 1, default: 0.2, description: "A pair whose share of matched points ends below this fails (it would not be a registration)."}
  min_constraint_ratio: {type: number, minimum: 0, maximum: 1, default: 0.1, description: "A pair whose final point pairs constrain the weakest translation direction less than this times the strongest fails as degenerate (measured on garden-house: the outdoor scan seeing one wall 0.067, a false registration 0.3 m off; every correct pair 0.16 or more)."}
  residual:
    type: object
    additionalProperties: false
    default: {}
    description: "The overlap residual reported per sequential pair (REFERENCE_slam6d.md): points within max_range_m, nearest-point distances below max_distance_m kept."
    properties:
      max_range_m: {type: number, exclusiveMinimum: 0, default: 5.0}
      max_distance_m: {type: number, exclusiveMinimum: 0, default: 0.25}
  compare_with:
    type: object
    additionalProperties: false
    required: [name, poses]
    description: A reference solution (e.g. another program's poses) whose overlap residual is reported beside ICP's.
    properties:
      name: {type: string, pattern: "^[A-Za-z0-9_ .-]+$"}
      poses:
        type: object
        additionalProperties:
          type: array
          minItems: 4
          maxItems: 4
          items: {type: array, minItems: 4, maxItems: 4, items: {type: number}}
