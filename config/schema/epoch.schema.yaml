$schema: "https://json-schema.org/draft/2020-12/schema"
title: stages.epoch
description: >
  The epoch registration of a later campaign onto the earlier one it names (`earlier`; stages/epoch.py,
  scanflow.epoch): coarse by FBR between the campaigns' scans, then point-to-plane ICP of the whole later
  model onto the earlier with Tukey's biweight, so that what changed does not pull the alignment.
type: object
additionalProperties: false
default: {}
properties:
  coarse:
    enum: [fbr, identity]
    default: fbr
    description: >
      fbr: the FBR pair (SIFT on the reflectance panoramas, stages.fbr's parameters) with the most inliers
      between the first `coarse_later_scans` later scans and every earlier scan; identity: the campaigns
      already share a site frame (a georeferenced site, or the same tracking frame), within the first ICP
      stage's correspondence distance.
  coarse_later_scans:
    type: integer
    minimum: 1
    default: 2
    description: Later scans tried against every earlier scan until one pair registers.
  voxel_m:
    type: number
    exclusiveMinimum: 0
    default: 0.02
    description: Both models are reduced to one mean point per cube of this edge for the ICP.
  normal_radius_m:
    type: number
    exclusiveMinimum: 0
    default: 0.06
    description: Neighbourhood radius of the earlier model's normals (point-to-plane).
  icp:
    type: array
    minItems: 1
    default:
      - {max_correspondence_m: 0.2, tukey_m: 0.1, iterations: 30}
      - {max_correspondence_m: 0.05, tukey_m: 0.03, iterations: 30}
      - {max_correspondence_m: 0.02, tukey_m: 0.01, iterations: 50}
    description: >
      Coarse-to-fine ICP stages: point pairs farther than max_correspondence_m are not formed; residuals
      beyond tukey_m (Tukey's biweight scale) get no weight. The last stage's tukey_m decides what counts as
      stable: keep it above the scanner's noise and below the changes to be found (demo: 2 mm noise, an
      8 mm plaster loss).
    items:
      type: object
      additionalProperties: false
      required: [max_correspondence_m, tukey_m, iterations]
      properties:
        max_correspondence_m: {type: number, exclusiveMinimum: 0}
        tukey_m: {type: number, exclusiveMinimum: 0}
        iterations: {type: integer, minimum: 1}
  min_overlap:
    type: number
    minimum: 0
    maximum: 1
    default: 0.3
    description: >
      Share of the later model's points that must lie within the last stage's correspondence distance of
      the earlier model after the registration; below it the campaigns are taken to share no overlap (an
      error naming the earlier campaign).
  jackknife:
    type: boolean
    default: true
    description: >
      The transform's covariance by leaving each later scan out in turn (the level of detection uses it);
      false: the formal covariance of the normal equations, which treats every point as independent and is
      far too small (demo: 4 micrometres against 0.3 mm).
  jackknife_iterations:
    type: integer
    minimum: 1
    default: 20
    description: ICP iterations of each leave-one-scan-out run (it starts at the solution).
