# daemon/: stationctl (the offline and maintenance tool); stationd joins it later.
add_executable(stationctl
  cmd_calibrate.cpp
  cmd_measure.cpp
  cmd_triangulate.cpp
  report.cpp
  stationctl_main.cpp
)
target_link_libraries(stationctl PRIVATE
  station::calib station::measure CLI11::CLI11 nlohmann_json::nlohmann_json station::options
  opencv_imgcodecs opencv_imgproc)
install(TARGETS stationctl)
