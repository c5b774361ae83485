# PDAL's Autzen sample (shared/data/pdal_las_laz_ptx_samples/autzen_trim.laz): airborne lidar of the
# Autzen stadium, Oregon, georeferenced in NAD83(HARN) / Oregon GIC Lambert (ft), EPSG:2994 (the file's
# own WKT, which PROJ finds equal to EPSG:2994). Coordinates are in international feet, as the CRS says,
# around 637 000 / 849 000: the export chooses LAS offsets from the data. Not a terrestrial
# scan: one tile, nothing to register; the site exercises the LAS driver and a georeferenced export.
site:
  id: autzen
  name: PDAL test sample (Autzen stadium)
  monument: Autzen stadium surroundings (airborne lidar sample)
  location: Eugene, Oregon, USA
  crs: "EPSG:2994"
  operator: Oregon LiDAR Consortium (via PDAL's test suite)
  organisation: PDAL
  licence: PDAL BSD
  description: 110,000 airborne lidar points as LAZ (LAS 1.2, point format 3) with 8-bit intensity and RGB.
  instruments:
    scanner:
      model: airborne lidar (not recorded)
      serial: null
raw_dir: $SCANFLOW_DATA/pdal_las_laz_ptx_samples
days:
  - id: day1
    scans:
      - id: autzen-laz
        scan: {file: autzen_trim.laz, driver: las}
