# Google Benchmark programs: they measure and print, they do not pass or fail.
add_executable(bench_calibrate bench_calibrate.cpp)
target_link_libraries(bench_calibrate PRIVATE station::sim benchmark::benchmark)
add_executable(bench_render bench_render.cpp)
target_link_libraries(bench_render PRIVATE station::sim benchmark::benchmark)
if(TARGET station_drivers)
  add_executable(bench_capture bench_capture.cpp)
  target_link_libraries(bench_capture PRIVATE station::drivers station::backends station_test_support
    benchmark::benchmark)
endif()

add_executable(bench_measure bench_measure.cpp)
target_link_libraries(bench_measure PRIVATE station::measure opencv_imgproc benchmark::benchmark)
# Stereo cycles from the simulated rig: the sim backend and the project's fake GigE cameras.
add_executable(bench_sim_capture bench_sim_capture.cpp)
target_link_libraries(bench_sim_capture PRIVATE station::sim station::backends station_test_support
  benchmark::benchmark)
# Trigger-to-result latency of stationd on the sim, driven over Modbus TCP as a PLC would.
find_package(PkgConfig REQUIRED)
pkg_check_modules(BENCH_MODBUS REQUIRED IMPORTED_TARGET libmodbus)
add_executable(bench_plc_latency bench_plc_latency.cpp)
target_link_libraries(bench_plc_latency PRIVATE station_daemon_plc station_daemon_service
  station_test_support CLI11::CLI11 PkgConfig::BENCH_MODBUS benchmark::benchmark)
target_compile_definitions(bench_plc_latency PRIVATE
  STATION_SIM_CONFIG="${PROJECT_SOURCE_DIR}/systemd/stationd.sim.toml")
add_dependencies(bench_plc_latency stationd)
