# 3DTK's three example scans (shared/data/3dtk_dat): a mobile robot's 3D scans with odometry poses.
site:
  id: 3dtk-dat
  name: 3DTK example scans (Osnabrueck robot campaign)
  monument: University building corridor (3DTK bundled example "dat")
  location: Osnabrueck, Germany
  crs: null
  operator: 3DTK authors (University of Osnabrueck / Wuerzburg)
  organisation: 3DTK - The 3D Toolkit
  licence: GPLv3 (3DTK repository)
  description: Three real scans, 81,360 points each, with odometry poses; no reflectance or colour.
  instruments:
    scanner:
      make: SICK
      model: LMS 2D scanner on a rotating unit (Kurt3D robot)
      serial: null
raw_dir: $SCANFLOW_DATA/3dtk_dat
days:
  - id: day1
    scans:
      - id: scan000
        scan: {file: scan000.3d, driver: 3dtk-uos}
        pose: {file: scan000.pose, driver: 3dtk-pose}
      - id: scan001
        scan: {file: scan001.3d, driver: 3dtk-uos}
        pose: {file: scan001.pose, driver: 3dtk-pose}
      - id: scan002
        scan: {file: scan002.3d, driver: 3dtk-uos}
        pose: {file: scan002.pose, driver: 3dtk-pose}
