# libE57's reference sample "pumpA" (shared/data/e57_pump_libe57): one structured terrestrial scan of
# a pump room with intensity and colour, and one embedded photo.
site:
  id: pump-e57
  name: libE57 sample scan pumpA
  monument: Industrial pump room (libE57 reference data)
  location: unknown
  crs: null
  operator: unknown (libE57 example data)
  organisation: libE57 / ASTM E57 example data
  licence: libE57 Test Data License (modified MIT for data)
  description: One scan, 155,201 points on a 1074 x 345 grid, intensity and RGB, pose identity.
  instruments:
    scanner:
      model: terrestrial laser scanner (model not recorded in the file)
      serial: null
    camera:
      make: Kodak
      model: EasyShare C743
      serial: null
raw_dir: $SCANFLOW_DATA/e57_pump_libe57
days:
  - id: day1
    date: "2008-06-19"
    scans:
      - id: pumpA
        scan: {file: pumpAVisualReferenceImage.e57, driver: e57, index: 0}
