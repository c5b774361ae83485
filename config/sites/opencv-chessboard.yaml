# OpenCV's real chessboard photos (shared/data/opencv_chessboard_stereo, left camera): the intrinsics
# stage alone. Reference: left_intrinsics.yml in the same folder (OpenCV's own calibration).
site:
  id: opencv-chessboard
  name: OpenCV sample chessboard images (left camera)
  monument: none (camera calibration set)
  location: unknown
  crs: null
  operator: OpenCV project
  organisation: OpenCV
  licence: Apache-2.0 AND BSD-3-Clause
  description: 13 greyscale 640 x 480 photos of a 9 x 6 inner-corner board with 25 mm squares.
  instruments:
    camera:
      model: unknown (OpenCV sample stereo rig, left camera)
      serial: null
raw_dir: $SCANFLOW_DATA/opencv_chessboard_stereo
camera:
  board: {cols: 9, rows: 6, square_m: 0.025}
  intrinsic_photos:
    driver: image
    files: [left01.jpg, left02.jpg, left03.jpg, left04.jpg, left05.jpg, left06.jpg, left07.jpg, left08.jpg, left09.jpg, left11.jpg, left12.jpg, left13.jpg, left14.jpg]
stop_after: intrinsics  # a camera-only site: no scans, the run ends with the calibrated camera
days: []
