# PDAL's PTX sample (shared/data/pdal_las_laz_ptx_samples/1.2-with-color.ptx): 1,065 points of the
# Autzen airborne sample re-packed by PDAL as a Leica PTX grid of 15 x 71 with an identity scanner pose,
# in the coordinates of the LAS it came from (around 637 000 / 849 000, no CRS recorded). One scan:
# nothing to register; the site exercises the PTX driver and an export far from the origin.
site:
  id: pdal-ptx
  name: PDAL test sample (PTX)
  monument: Autzen stadium surroundings (airborne lidar sample)
  location: Eugene, Oregon, USA
  crs: null
  operator: Oregon LiDAR Consortium (via PDAL's test suite)
  organisation: PDAL
  licence: PDAL BSD
  description: 1,065 points as a 15 x 71 PTX grid with intensity 0..1 and RGB.
  instruments:
    scanner:
      model: airborne lidar (not recorded)
      serial: null
raw_dir: $SCANFLOW_DATA/pdal_las_laz_ptx_samples
days:
  - id: day1
    scans:
      - id: color-ptx
        scan: {file: 1.2-with-color.ptx, driver: ptx}
