$schema: "https://json-schema.org/draft/2020-12/schema"
title: stages.change
description: >
  Change detection between the earlier campaign and this one (stages/change.py, scanflow.change) with
  py4dgeo's M3C2 (Lague et al. 2013), the level of detection including both campaigns' registration
  uncertainty and the epoch registration's.
type: object
additionalProperties: false
default: {}
properties:
  core_spacing_m:
    type: number
    exclusiveMinimum: 0
    default: 0.05
    description: Core points on a regular spacing of the earlier model (one real point per cube of this edge).
  point_spacing_m:
    type: number
    minimum: 0
    default: 0.005
    description: >
      Both campaigns' points are thinned to one real point (not a mean) per cube of this edge before M3C2;
      0 keeps all. Means would shrink the spread M3C2 measures.
  normal_radius_m:
    type: number
    exclusiveMinimum: 0
    default: 0.1
    description: >
      M3C2's normal scale D (py4dgeo's normal_radii): the earlier points within it give each core point's
      normal, oriented towards the scanner that saw the core point (positive distance: towards the room).
  cylinder_radius_m:
    type: number
    exclusiveMinimum: 0
    default: 0.05
    description: M3C2's projection scale d (py4dgeo's cyl_radius).
  max_distance_m:
    type: number
    exclusiveMinimum: 0
    default: 0.1
    description: >
      Half the cylinder's length: changes beyond it along the normal are not measured by M3C2 (a surface gone
      or new is found by the free-space test instead).
  aggregation:
    enum: [median, mean]
    default: median
    description: >
      How each cylinder's points give its position along the normal: median with the interquartile range as
      spread (py4dgeo's robust aggregation), or Lague's mean and standard deviation. The median is not
      pulled by the few points of a reveal or a column's far side a cylinder catches at an edge (demo:
      0.82 % of the unchanged core points flagged against 0.96 % with the mean).
  min_points:
    type: integer
    minimum: 2
    default: 5
    description: Fewest points of each campaign in a core point's cylinder for a distance.
  confidence:
    type: number
    exclusiveMinimum: 0
    exclusiveMaximum: 1
    default: 0.95
    description: Confidence of the level of detection (0.95 gives Lague's 1.96).
  free_space_tolerance_m:
    type: number
    exclusiveMinimum: 0
    default: 0.05
    description: >
      A surface of one campaign is "gone" (or "new") when a scan of the other saw through its place: measured
      a range beyond it by more than this in its direction.
  registration_sigma_floor_m:
    type: number
    minimum: 0
    default: 0.0
    description: >
      A floor under the registration uncertainty along the normal (1 sigma), for campaigns whose covariances
      are not trusted (0: the covariances as they are).
  registration_from_stable:
    type: boolean
    default: true
    description: >
      Also estimate the registration error from the distances themselves, as Lague et al. (2013) advise:
      the robust spread of the M3C2 distances over the compared core points (most of a monument does not
      change) less what the cylinders' spreads explain; the larger of it and the covariances' figure is
      used. The covariances alone are too small where the pose graph's point pairs are taken as
      independent (demo: 0.24 mm against about 0.5 mm of true registration error).
  colour_limit_m:
    type: number
    exclusiveMinimum: 0
    default: 0.02
    description: The change map's colour scale runs from minus to plus this distance.
