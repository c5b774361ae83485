$schema: https://json-schema.org/draft/2020-12/schema
title: stages.fbr
description: >
  Feature-based registration (stages/fbr.py, scanflow/fbr.py): SIFT on the reflectance panoramas, Lowe's ratio
  test, RANSAC over congruent triangles of matches with Horn's closed form, a free-space test of each pose,
  refinement on the inliers. Defaults measured on the demo site, all 21 pairs: with the scanner grid the 6
  sequential pairs registered within 0.6 cm and 0.13 degree (equirectangular npz 0.8 cm / 0.14 degree, Mercator
  0.5 cm / 0.16 degree), 11 of the 15 other pairs too, none wrongly; ratio 0.7-0.85, inlier_m 0.02-0.1,
  side_tolerance_m 0.02-0.2, min_triangle_side_m 0.2-1.0 and 2000-50000 iterations all gave the same 6 of 6.
type: object
additionalProperties: false
default: {}
properties:
  projection:
    type: string
    default: equirectangular
    description: >
      Which panorama of the panorama stage to read (results/<site>/panoramas/<scan>/<projection>.npz), or "grid":
      the scanner's own row/column grid, which needs no panorama stage. Equirectangular: on the demo's weakest
      pair (scan003-scan004) it kept 22 inliers, Mercator 13 (its stretched upper rows gave 25-35 % fewer
      features), the grid 19; all three registered the 6 sequential pairs.
  reconnect_candidates:
    type: integer
    minimum: 0
    default: 3
    description: >
      A scan the registered pairs do not connect to the reference is tried against this many connected scans, those
      with the most ratio-test matches first; the first success is kept.
  ratio:
    type: number
    exclusiveMinimum: 0
    maximum: 1
    default: 0.8
    description: >
      Lowe's ratio test: a match is kept when its descriptor distance is below this times the second-nearest's.
      0.8 (Lowe 2004) kept the most correct matches of the weakest demo pair (scan003-scan004: 19 inliers; 0.7 gave
      14); 0.9 lost that pair to false matches.
  max_features:
    type: integer
    minimum: 0
    default: 0
    description: >
      Strongest SIFT keypoints kept per panorama, 0 for all (the demo: 4800-8700 per scan). Caps of 2000 lost every
      demo pair (the strongest responses sit on the floor mosaic, which does not match across positions); 4000 still
      registered all six sequential pairs, with fewer inliers.
  ransac_iterations:
    type: integer
    minimum: 1
    default: 20000
    description: >
      Triples of matches drawn per RANSAC round (evaluated together). At the demo's worst inlier share (12 %) 20000
      draws hold about 30 all-inlier triples; 2000 was still enough there, the cost is about 5 microseconds per
      draw.
  inlier_m:
    type: number
    exclusiveMinimum: 0
    default: 0.05
    description: >
      A match is an inlier when its two 3D points lie within this distance under the pose. The correct demo matches
      agree within 2 cm (median 1.1-1.3 cm, 99 % within 4.5 cm): a keypoint's point is the one at its rounded pixel,
      up to half a 0.25 degree pixel off.
  min_inliers:
    type: integer
    minimum: 3
    default: 12
    description: >
      Fewer inliers than this and the pair fails. Unrelated scans reach 4-8 inliers by chance; the weakest correct
      demo pair has 19.
  min_triangle_side_m:
    type: number
    exclusiveMinimum: 0
    default: 0.5
    description: >
      Every side of a RANSAC triangle must be at least this long in both scans, and its smallest height at least
      half of it (short or near-collinear triangles fix the rotation poorly).
  side_tolerance_m:
    type: number
    exclusiveMinimum: 0
    default: 0.05
    description: >
      A rigid motion keeps side lengths: the two triangles of a triple may differ by at most this per side (about
      inlier_m; it rejects most wrong triples before any pose is computed).
  free_space_tolerance_m:
    type: number
    exclusiveMinimum: 0
    default: 0.1
    description: >
      Free-space test: a point of one scan, put into the other's frame by the pose, violates that scan's free space
      when it lies nearer than the surface that scan saw in its direction (the nearest range per 0.5 degree bin)
      by more than this.
  max_free_space_violation:
    type: number
    minimum: 0
    maximum: 1
    default: 0.05
    description: >
      A pose is rejected (its inliers set aside and RANSAC run again, up to 4 poses) when more than this share of
      either scan's points violates the other's free space; 1 switches the test off. Correct demo poses: 0.1-1.6
      %; the poses that repeated structure (pilasters, wall texture) gives with more inliers than the true one:
      10-57 %. Without the test 9 of 21 demo pairs registered wrongly, scan003-scan004 among them.
  seed:
    type: integer
    minimum: 0
    default: 0
    description: Seed of the RANSAC draws (the same seed gives the same output bytes).
  pairs:
    type: array
    default: []
    description: >
      Per-pair overrides: each item names a pair of scan ids (either order) and any of the pair parameters above,
      which replace the stage's for that pair only (the first item naming a pair wins). The effective parameters
      of every pair are recorded in registration/fbr.json.
    items:
      type: object
      additionalProperties: false
      required:
      - pair
      properties:
        pair:
          type: array
          items:
            type: string
          minItems: 2
          maxItems: 2
          description: The two scan ids.
        ratio:
          type: number
          exclusiveMinimum: 0
          maximum: 1
          description: Overrides ratio for this pair.
        max_features:
          type: integer
          minimum: 0
          description: Overrides max_features for this pair.
        ransac_iterations:
          type: integer
          minimum: 1
          description: Overrides ransac_iterations for this pair.
        inlier_m:
          type: number
          exclusiveMinimum: 0
          description: Overrides inlier_m for this pair.
        min_inliers:
          type: integer
          minimum: 3
          description: Overrides min_inliers for this pair.
        min_triangle_side_m:
          type: number
          exclusiveMinimum: 0
          description: Overrides min_triangle_side_m for this pair.
        side_tolerance_m:
          type: number
          exclusiveMinimum: 0
          description: Overrides side_tolerance_m for this pair.
        free_space_tolerance_m:
          type: number
          exclusiveMinimum: 0
          description: Overrides free_space_tolerance_m for this pair.
        max_free_space_violation:
          type: number
          minimum: 0
          maximum: 1
          description: Overrides max_free_space_violation for this pair.
        seed:
          type: integer
          minimum: 0
          description: Overrides seed for this pair.
