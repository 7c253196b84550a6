# station::sim: synthetic scenes and data of the station's rig; the station-sim tool.
add_library(station_sim
  camera_rays.cpp
  render.cpp
  render_command.cpp
  rig_file.cpp
  scene_cylinder.cpp
  scene_target.cpp
  seed.cpp
  sensor.cpp
  synthetic_points.cpp
  truth.cpp
)
add_library(station::sim ALIAS station_sim)
target_link_libraries(station_sim
  PUBLIC station::calib opencv_core opencv_imgproc nlohmann_json::nlohmann_json
  PRIVATE opencv_imgcodecs
)

add_executable(station-sim station_sim_main.cpp)
target_link_libraries(station-sim PRIVATE station::sim CLI11::CLI11)
install(TARGETS station-sim)
