# stages.panorama: reflectance and range panoramas (stages/panorama.py, docs/panoramas.md).
$schema: "https://json-schema.org/draft/2020-12/schema"
type: object
additionalProperties: false
default: {}
description: Panorama images of each scan in several projections (Houshiar et al. 2013), read by fbr.
properties:
  projections:
    type: array
    minItems: 1
    uniqueItems: true
    items:
      enum: [equirectangular, cylindrical, mercator, miller, rectilinear, pannini, stereographic, zaxis, conic,
             equal_area_cylindrical, azimuthal]
    default: [equirectangular, cylindrical, mercator, miller, rectilinear, pannini, stereographic, zaxis, conic,
              equal_area_cylindrical, azimuthal]
    description: The projections to make, one P.npz and PNGs each.
  width_px:
    type: ["integer", "null"]
    minimum: 16
    maximum: 65535
    default: null
    description: Image width in pixels (all tiles together; rounded down to a multiple of tiles). null = from the projection's aspect ratio and the height (or the resolution).
  height_px:
    type: ["integer", "null"]
    minimum: 16
    maximum: 65535
    default: null
    description: Image height in pixels. null = from the aspect ratio and the width (or the resolution).
  resolution_deg:
    type: ["number", "null"]
    exclusiveMinimum: 0
    maximum: 10
    default: null
    description: Angular step (deg per pixel at the projection's centre) when neither width nor height is given. null = the scan's own step (its grid, else the median nearest-neighbour angle), but no finer than 0.1 deg (3600 pixels around, 3DTK's default width; finer panoramas cost FBR far more than they give it). Set it to keep a finer scan's full resolution.
  tiles:
    type: integer
    minimum: 2
    maximum: 36
    default: 3
    description: Tiles side by side for the limited-view projections (rectilinear needs 3 or more, pannini and stereographic 2 or more), each 360/tiles deg of azimuth.
  elevation_range_deg:
    type: ["array", "null"]
    items: {type: number, minimum: -90, maximum: 90}
    minItems: 2
    maxItems: 2
    default: null
    description: "[lowest, highest] elevation shown, deg. null = the scan's own min/max (works for tilted scanners); points outside are left out."
  pannini_d:
    type: number
    minimum: 0
    maximum: 10
    default: 1.0
    description: Pannini's d (0 = rectilinear, 1 = the classic Pannini).
  standard_parallel_deg:
    type: number
    minimum: -89
    maximum: 89
    default: 0.0
    description: Standard parallel of equal_area_cylindrical, deg (0 = Lambert, 45 = Gall-Peters).
  conic_parallels_deg:
    type: ["array", "null"]
    items: {type: number, minimum: -90, maximum: 90}
    minItems: 2
    maxItems: 2
    default: null
    description: The conic (Albers equal-area) projection's standard parallels, deg. null = the elevation range (3DTK); a nearly symmetric pair is moved apart so that the cone stays a cone.
  reflectance_scaling:
    enum: [linear, minmax, equalize]
    default: linear
    description: "How reflectance becomes 0..1 in P.npz and P_reflectance.png: linear from the scan's declared reflectance_range, minmax (1st..99th percentile), or equalize (histogram equalisation). fbr applies its own contrast step."
