# A real lidar sweep and a camera photo with their calibration (shared/data/pjlab_lidar_camera_pair):
# the colour stage colours the cloud from the photo with the given intrinsics and extrinsic.
site:
  id: pjlab-pair
  name: PJLab OpenCalib lidar-camera sample
  monument: Urban road scene (calibration sample)
  location: Shanghai, China
  crs: null
  operator: PJLab ADG (OpenCalib)
  organisation: Shanghai AI Laboratory
  licence: Apache-2.0 (repository)
  description: 78,238 lidar points with intensity 0..254 (metres, sensor frame) and one 1920 x 1200 photo.
  instruments:
    scanner:
      model: roof multi-beam automotive lidar (not recorded)
      serial: null
    camera:
      model: center camera (not recorded)
      serial: null
raw_dir: $SCANFLOW_DATA/pjlab_lidar_camera_pair
camera:
  intrinsics: {file: center_camera-intrinsic.json, driver: pjlab-intrinsic}
  extrinsic: {file: top_center_lidar-to-center_camera-extrinsic.json, driver: pjlab-extrinsic}
days:
  - id: day1
    scans:
      - id: sweep0
        scan: {file: 0.pcd, driver: pcd}
        photos: {files: [0.png], driver: image}
