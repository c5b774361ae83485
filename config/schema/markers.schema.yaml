$schema: "https://json-schema.org/draft/2020-12/schema"
title: stages.markers
description: >-
  Reflective-marker blobs per scan for the tracking calibration (stages/markers.py, scanflow/markers.py):
  pixels whose reflectance, divided by the incidence factor a + (1 - a) cos(incidence), reaches the
  threshold, joined over the scanner grid; each blob's centre found on the marker's plane from the grid's rays.
type: object
additionalProperties: false
properties:
  threshold: {type: number, exclusiveMinimum: 0, default: 0.9, description: "Incidence-corrected reflectance of a marker pixel (the simulated markers have 0.99, every other surface at most 0.85)."}
  incidence_floor: {type: number, minimum: 0, maximum: 1, default: 0.35, description: "a in the incidence factor a + (1 - a) cos(incidence) of the range-corrected reflectance; 1 turns the correction off (markers whose return does not depend on the angle)."}
  min_reflectance: {type: number, minimum: 0, maximum: 1, default: 0.25, description: Raw reflectance below this is never a marker pixel (the correction would amplify noise).}
  max_incidence_deg: {type: number, exclusiveMinimum: 0, maximum: 90, default: 65.0, description: "Markers seen more obliquely are ignored: there the correction amplifies normal errors and bright walls pass as markers (with 80 deg the demo's scan000 gave 55 blobs, 6 of them markers; with 65 deg the 6 alone)."}
  max_corrected: {type: number, exclusiveMinimum: 0, default: 1.1, description: A blob brighter than this after the correction has a wrong normal (a curved surface or an edge) and is rejected.}
  min_points: {type: integer, minimum: 1, default: 1, description: Fewest points of a blob.}
  max_diameter_m: {type: number, exclusiveMinimum: 0, default: 0.4, description: Blobs wider than this are bright surfaces, not markers.}
  radius_m: {type: ["number", "null"], exclusiveMinimum: 0, default: null, description: "The markers' radius when known (all alike): narrows the centre of blobs of few points (null: unknown)."}
  plane_tolerance_m: {type: number, exclusiveMinimum: 0, default: 0.02, description: A pixel within this of the marker's plane is on it (the ring of non-marker pixels around a blob is taken from these).}
  centre_samples: {type: integer, minimum: 5, maximum: 201, default: 41, description: Candidate centres per axis in the search for the disc centres consistent with the grid.}
  sigma_floor_m: {type: number, exclusiveMinimum: 0, default: 0.001, description: Smallest centre uncertainty given to a blob (its weight in the pose fit is 1 / sigma^2).}
