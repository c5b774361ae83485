$schema: "https://json-schema.org/draft/2020-12/schema"
title: stages.pairs
description: >
  The candidate pairs that feature-based registration tries (stages/pairs.py): always the sequential
  pairs (scan n and n-1 in campaign order), plus pairs given here, plus, when `auto_from` names a pose
  source, the pairs that source puts close together and overlapping.
type: object
additionalProperties: false
properties:
  explicit:
    type: array
    default: []
    description: Extra pairs to register, like the edges of a floor-plan graph.
    items: {type: array, minItems: 2, maxItems: 2, items: {type: string}}
  auto_from:
    enum: [null, prior, odometry, tracking]
    default: null
    description: Pose source whose close, overlapping scans become candidate pairs (null for none).
  max_distance_m: {type: number, exclusiveMinimum: 0, default: 8.0, description: "auto_from: scanner positions at most this far apart."}
  min_overlap: {type: number, minimum: 0, maximum: 1, default: 0.1, description: "auto_from: share of one scan's points near the other's (voxel 0.2 m, 0.3 m tolerance: the source's poses are rough)."}
