# PDAL's test samples (shared/data/pdal_las_laz_ptx_samples): airborne lidar of the Autzen stadium,
# Oregon, in PTX, LAS and LAZ. Not terrestrial scans: a site to exercise the PTX and LAS/LAZ drivers.
site:
  id: pdal-samples
  name: PDAL test samples (Autzen stadium)
  monument: Autzen stadium surroundings (airborne lidar sample)
  location: Eugene, Oregon, USA
  crs: null
  operator: Oregon LiDAR Consortium (via PDAL's test suite)
  organisation: PDAL
  licence: PDAL BSD
  description: 1,065 points as PTX and LAS (the same points), 110,000 points as LAZ; intensity and RGB.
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
      - id: color-las
        scan: {file: 1.2-with-color.las, driver: las}
      - id: autzen-laz
        scan: {file: autzen_trim.laz, driver: las}
