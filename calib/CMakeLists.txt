# station::calib: camera models, DLT, decomposition, refinement, stereo rig, target, files.
add_library(station_calib
  atomic_file.cpp
  calib_file.cpp
  calibrate_images.cpp
  camera_covariance.cpp
  camera.cpp
  camera_yaml.cpp
  correspondence_csv.cpp
  cross_validation.cpp
  decompose.cpp
  detect_corners.cpp
  detect_dots.cpp
  distortion.cpp
  dlt.cpp
  image_file.cpp
  input_file.cpp
  laser_plane.cpp
  model_selection.cpp
  paper_rig.cpp
  perspective_bias.cpp
  refine.cpp
  stereo.cpp
  target.cpp
  target_detect.cpp
  target_file.cpp
  target_labels.cpp
  target_lattice.cpp
  target_overlay.cpp
  triangulate.cpp
)
add_library(station::calib ALIAS station_calib)
target_link_libraries(station_calib
  PUBLIC station::options Eigen3::Eigen Ceres::ceres opencv_core
  PRIVATE station::numeric_options opencv_calib3d opencv_imgproc opencv_imgcodecs
)
