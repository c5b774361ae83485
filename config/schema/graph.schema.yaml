$schema: "https://json-schema.org/draft/2020-12/schema"
title: stages.graph
description: >
  The graph the global optimisation runs on (stages/graph.py): the pairs ICP registered, the pairs given
  in `stages.pairs.explicit` that overlap, and loop pairs: scans the ICP poses put close together whose
  points overlap. Failed pairs never enter it.
type: object
additionalProperties: false
properties:
  loops: {type: boolean, default: true, description: Add loop pairs found from the ICP poses.}
  max_distance_m: {type: number, exclusiveMinimum: 0, default: 10.0, description: Loop pairs' scanner positions at most this far apart.}
  min_overlap: {type: number, minimum: 0, maximum: 1, default: 0.2, description: "Share of one scan's reduced points within `tolerance_m` of the other's."}
  voxel_m: {type: number, exclusiveMinimum: 0, default: 0.1, description: Reduction for the overlap test.}
  tolerance_m: {type: number, exclusiveMinimum: 0, default: 0.1}
