$schema: "https://json-schema.org/draft/2020-12/schema"
title: stages.tracking
description: >-
  Tracking-system calibration (stages/tracking.py, scanflow/tracking_calibration.py): blobs matched to the
  markers without a prior pose, X = mean of inv(T_track_sensor,i) T_track_scan,i over the scans, every
  scan placed by T_track_sensor,i X.
type: object
additionalProperties: false
properties:
  tolerance_m: {type: number, exclusiveMinimum: 0, default: 0.02, description: "A triangle side or a blob-marker distance agrees within this plus 3 sigma of the blobs involved."}
  min_markers: {type: integer, minimum: 3, default: 3, description: Fewest markers matched in a scan for its pose (with exactly 3 an ambiguous assignment fails the scan).}
  min_side_m: {type: number, minimum: 0, default: 0.5, description: Blob triangles with a shorter side are not tried (their rotation is poor).}
  max_triangles: {type: integer, minimum: 1, default: 20000, description: Blob triangles tried per scan; beyond that a seeded sample.}
  seed: {type: integer, minimum: 0, default: 0, description: Seed of that sample.}
  sample_outlier_factor: {type: number, exclusiveMinimum: 0, default: 3.0, description: "Tracking samples of a stop farther than this times the median deviation from the median position (or the mean rotation) are dropped (multipath jumps near windows and chandeliers)."}
  sample_floor_m: {type: number, minimum: 0, default: 0.001, description: ... but never a sample closer than this to the median position.}
  sample_floor_deg: {type: number, minimum: 0, default: 0.02, description: ... or closer than this to the mean rotation.}
  max_fit_rms_m: {type: number, exclusiveMinimum: 0, default: 0.02, description: "A scan whose marker fit has a larger weighted RMS (weights 1 / sigma^2) is not used for X (it is still placed)."}
  reject_factor: {type: number, exclusiveMinimum: 0, default: 3.0, description: "A scan whose X_i deviates from the mean by more than this times the median deviation (and by more than reject_min_m or reject_min_deg) is dropped from the average, the worst first."}
  reject_min_m: {type: number, minimum: 0, default: 0.01, description: Translation deviation a scan may always have.}
  reject_min_deg: {type: number, minimum: 0, default: 0.1, description: Rotation deviation a scan may always have.}
  min_scans: {type: integer, minimum: 1, default: 1, description: Fewer scans left for the average and the calibration fails.}
  consensus_m: {type: [number, "null"], exclusiveMinimum: 0, default: null, description: "X is averaged over the largest group of scans whose X_i agree within this and consensus_deg (a standing sensor's multipath bias differs per stop: biased scans scatter, clean ones agree); null (default): all scans start the average, the outlier test alone decides."}
  consensus_deg: {type: number, exclusiveMinimum: 0, default: 0.1, description: Rotation tolerance of the consensus.}
