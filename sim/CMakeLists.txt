# station::sim: synthetic scenes and data of the station's rig; the station-sim tool.
add_library(station_sim synthetic_points.cpp)
add_library(station::sim ALIAS station_sim)
target_link_libraries(station_sim PUBLIC station::calib)

add_executable(station-sim station_sim_main.cpp)
target_link_libraries(station-sim PRIVATE station::sim CLI11::CLI11)
install(TARGETS station-sim)
