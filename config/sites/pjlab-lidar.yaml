# One real automotive lidar sweep (shared/data/pjlab_lidar_camera_pair/0.pcd, ASCII PCD), read by the
# generic ASCII driver; its photo and calibration serve the colouring stage later.
site:
  id: pjlab-lidar
  name: PJLab OpenCalib lidar-camera sample
  monument: Urban road scene (calibration sample)
  location: Shanghai, China
  crs: null
  operator: PJLab ADG (OpenCalib)
  organisation: Shanghai AI Laboratory
  licence: Apache-2.0 (repository)
  description: 78,238 points with intensity 0..254, metres, sensor frame.
  instruments:
    scanner:
      model: roof multi-beam automotive lidar (not recorded)
      serial: null
raw_dir: $SCANFLOW_DATA/pjlab_lidar_camera_pair
days:
  - id: day1
    scans:
      - id: sweep0
        scan:
          file: 0.pcd
          driver: ascii
          columns: [x, y, z, reflectance]
          skip_lines: 11
