$schema: "https://json-schema.org/draft/2020-12/schema"
title: stages.global
description: >
  The global registration (stages/global_registration.py, scanflow.lum): all scan poses at once over the
  registered pairs of the graph (Borrmann et al. 2008), point pairs re-found between outer iterations.
type: object
additionalProperties: false
default: {}
properties:
  voxel_m:
    type: number
    minimum: 0
    default: 0.1
    description: >
      Edge of the voxel cubes the points are reduced to (one mean point per cube) before pairing; 0 keeps
      every point. Smaller is slower and, on dense scans, not more accurate (demo: 0.1 m gives 0.87 mm median
      in 6 rounds and 11 s, 0.05 m 0.90 mm in 31 rounds and 243 s).
  max_range_m:
    type: [number, "null"]
    exclusiveMinimum: 0
    default: null
    description: Points farther than this from their scanner are not used (null = no limit).
  max_pair_distance_m:
    type: number
    exclusiveMinimum: 0
    default: 0.1
    description: >
      Closest points farther apart than this (after moving both scans by their current poses) are not
      paired. Keep it below the thinnest wall, or the two faces of a wall are pulled together.
  outer_iterations:
    type: integer
    minimum: 1
    default: 100
    description: Most rounds of pairing and solving; the report says when the poses were still moving.
  epsilon:
    type: number
    exclusiveMinimum: 0
    default: 1.0e-4
    description: >
      Stop when no pose moved more than this in a round, in metres and in radians (both must be below it).
      0.1 mm suits rooms scanned at a few mm noise; a sub-millimetre object (the bunny) needs less.
  inner_iterations:
    type: integer
    minimum: 1
    default: 20
    description: Most Gauss-Newton / Levenberg-Marquardt steps of the pose-graph solve in each round.
  min_point_pairs:
    type: integer
    minimum: 3
    default: 50
    description: >
      An edge with fewer point pairs has no say in a round; if it still has fewer at the end it is
      reported as failed.
  pairing:
    enum: [mutual, closest]
    default: mutual
    description: >
      mutual: keep a point pair only when each point is the other's closest (drops the points of a scan's
      non-overlapping part that pile onto the other scan's border and pull the borders together; halves the
      error against bun.conf on the Stanford bunny); closest: every closest point within max_pair_distance_m,
      as in Borrmann et al.
  method:
    enum: [lm, gn]
    default: lm
    description: >
      The pose-graph solver: Levenberg-Marquardt (Gauss-Newton steps, damped only when a step raises the
      objective) or plain Gauss-Newton.
  measurement:
    enum: [point_to_point, point_to_plane]
    default: point_to_plane
    description: >
      How an edge's relative pose comes from its point pairs: point_to_point is Borrmann's closed-form
      minimum (as in the paper); point_to_plane (default) minimises the distances of one scan's points to the other's local planes
      (same pairs, same information matrix), which removes the bias of pairing voxel centres of two
      different sampling grids (demo: 0.51 mm median, 0.73 mm max against 0.87 / 2.62 mm point-to-point).
