# station::sim: synthetic scenes and data of the station's rig, the sim backend behind the drivers
# interfaces, and the fake GigE Vision camera server; the station-sim and station-fake-camera tools.
add_library(station_sim
  camera_rays.cpp
  render.cpp
  render_command.cpp
  rig_file.cpp
  scene_cylinder.cpp
  scene_target.cpp
  seed.cpp
  sensor.cpp
  sim_camera.cpp
  sim_camera_options.cpp
  sim_faults.cpp
  sim_laser.cpp
  sim_views.cpp
  sim_wiring.cpp
  synthetic_points.cpp
  truth.cpp
)
add_library(station::sim ALIAS station_sim)
# The cylinder's ray casting works on vectors of four doubles (sim/scene_cylinder.cpp): without
# errno for the maths functions a square root of a vector is one instruction (the values are
# the same), and a four-double vector, which changes the ABI without AVX, never crosses a call
# (its functions are inlined into the AVX2 kernels).
set_source_files_properties(scene_cylinder.cpp PROPERTIES COMPILE_OPTIONS "-fno-math-errno;-Wno-psabi")
find_package(Threads REQUIRED)
target_link_libraries(station_sim
  PUBLIC station::calib station::drivers opencv_core opencv_imgproc nlohmann_json::nlohmann_json
  PRIVATE station::numeric_options opencv_imgcodecs Threads::Threads
)

# The sim backend's registrar (drivers/registry.h), linked whole through station::backends.
add_library(station_sim_backend OBJECT sim_backend.cpp)
target_link_libraries(station_sim_backend PUBLIC station_sim PRIVATE station::numeric_options)

add_executable(station-sim station_sim_main.cpp)
target_link_libraries(station-sim PRIVATE station::sim CLI11::CLI11)
install(TARGETS station-sim)

# The fake GigE Vision cameras are Aravis's ArvGvFakeCamera serving rendered frames; without
# Aravis the rest of the simulator still builds.
if(STATION_WITH_ARAVIS)
  find_package(PkgConfig REQUIRED)
  # A prefix of our own: drivers/ imports aravis-0.8 too, and imported targets are per directory.
  pkg_check_modules(SIM_ARAVIS REQUIRED IMPORTED_TARGET aravis-0.8)
  target_sources(station_sim PRIVATE fake_gv_server.cpp gv_relay.cpp)
  target_link_libraries(station_sim PRIVATE PkgConfig::SIM_ARAVIS)
  target_compile_definitions(station_sim PUBLIC STATION_SIM_WITH_FAKE_GV=1)

  add_executable(station-fake-camera station_fake_camera_main.cpp)
  target_link_libraries(station-fake-camera PRIVATE station::sim CLI11::CLI11)
  install(TARGETS station-fake-camera)
else()
  target_compile_definitions(station_sim PUBLIC STATION_SIM_WITH_FAKE_GV=0)
endif()
