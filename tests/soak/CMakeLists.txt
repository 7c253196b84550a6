# stationd-soak (stationd_soak.cpp, docs/soak.md): stationd on the sim backend through many PLC
# handshake cycles. It reuses the integration tests' harness (tests/daemon/stationd_harness.h),
# which is a header on GoogleTest, so it links gtest without gtest_main.
if(NOT TARGET stationd OR NOT TARGET stationctl)
  return()  # the daemon is not built
endif()
find_package(PkgConfig REQUIRED)
pkg_check_modules(SOAK_MODBUS REQUIRED IMPORTED_TARGET libmodbus)
add_executable(stationd-soak stationd_soak.cpp)
target_link_libraries(stationd-soak PRIVATE station_test_support station::options station_daemon_service
  PkgConfig::SOAK_MODBUS CLI11::CLI11 nlohmann_json::nlohmann_json GTest::gtest)
target_compile_definitions(stationd-soak PRIVATE
  STATION_TEST_DATA_DIR="${PROJECT_SOURCE_DIR}/tests/data"
  STATION_BINARY_DIR="${PROJECT_BINARY_DIR}")
add_dependencies(stationd-soak stationd stationctl)

# CI's short soak: a few thousand cycles, the same limits, except that the heartbeat's is a guard
# against a stopped heartbeat (10 s) rather than the 2 s of the full run, because a busy CI
# machine can hold the poller itself back for longer than a second.
add_test(NAME soak.short COMMAND stationd-soak --cycles 3000 --warmup 1000 --progress-every 0
  --max-heartbeat-gap-s 10)
set_tests_properties(soak.short PROPERTIES LABELS soak TIMEOUT 1800)
