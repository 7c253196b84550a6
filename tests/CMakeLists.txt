# Tests: one GoogleTest executable per tests/<module>/test_*.cpp, registered with CTest.
include(GoogleTest)


# station_add_tests(<dir> <libraries...>): every test_*.cpp in <dir> becomes an executable.
function(station_add_tests dir)
  file(GLOB sources CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/${dir}/test_*.cpp)
  set(targets)
  foreach(source IN LISTS sources)
    get_filename_component(name ${source} NAME_WE)
    set(target ${dir}_${name})
    add_executable(${target} ${source})
    target_link_libraries(${target} PRIVATE ${ARGN} station_test_support
      GTest::gtest GTest::gmock GTest::gtest_main)
    target_compile_definitions(${target} PRIVATE
      STATION_TEST_DATA_DIR="${CMAKE_CURRENT_SOURCE_DIR}/data"
      STATION_BINARY_DIR="${PROJECT_BINARY_DIR}")
    # Tests that stream from fake GigE cameras count lost packets and time disconnects: they run
    # alone, so that a parallel test's load does not become their packet loss.
    set(serial FALSE)
    if(name MATCHES "fake|aravis")
      set(serial TRUE)
    endif()
    gtest_discover_tests(${target} TEST_PREFIX "${dir}." DISCOVERY_TIMEOUT 60
      PROPERTIES TIMEOUT 600 RUN_SERIAL ${serial})
    list(APPEND targets ${target})
  endforeach()
  set(station_test_targets ${targets} PARENT_SCOPE)
endfunction()

station_add_tests(calib station::calib opencv_calib3d nlohmann_json::nlohmann_json)
# The image-based calibration tests render their images with the station-sim tool.
foreach(t IN LISTS station_test_targets)
  add_dependencies(${t} station-sim)
endforeach()
station_add_tests(sim station::sim station::measure station::backends)
# tests/sim/test_station_capture.cpp runs the station-capture tool (its target is in drivers/).
foreach(t IN LISTS station_test_targets)
  add_dependencies(${t} station-sim station-capture)
  if(TARGET station-fake-camera)
    add_dependencies(${t} station-fake-camera)
  endif()
endforeach()
# The fake GigE camera test measures what it receives against the renders read from PNG files.
target_link_libraries(sim_test_fake_gv_server PRIVATE station::measure opencv_imgcodecs)
station_add_tests(measure station::measure station::sim)
if(TARGET station_drivers)
  station_add_tests(drivers station::drivers station::backends)
  # test_aravis_fake.cpp runs station-capture against Aravis's fake cameras.
  foreach(t IN LISTS station_test_targets)
    add_dependencies(${t} station-capture)
  endforeach()
endif()
if(TARGET stationctl)
  find_package(SQLite3 REQUIRED)  # test_result_store makes foreign databases with the C API
  # The daemon tests run the stationctl and stationd binaries (STATION_BINARY_DIR/daemon/...);
  # the unit tests of the daemon's parts link the part they test.
  station_add_tests(daemon station::calib nlohmann_json::nlohmann_json opencv_imgcodecs)
  foreach(t IN LISTS station_test_targets)
    add_dependencies(${t} stationctl stationd station-sim)
    if(TARGET station-capture)
      add_dependencies(${t} station-capture)  # test_stationctl_bit_depth.cpp captures frames
    endif()
  endforeach()
  foreach(t daemon_test_config)
    if(TARGET ${t})
      target_link_libraries(${t} PRIVATE station_daemon_config)
    endif()
  endforeach()
  foreach(t daemon_test_result_store daemon_test_history)
    if(TARGET ${t})
      target_link_libraries(${t} PRIVATE station_daemon_store SQLite::SQLite3)
    endif()
  endforeach()
  foreach(t daemon_test_plc_link daemon_test_modbus_server daemon_test_registers)
    if(TARGET ${t})
      target_link_libraries(${t} PRIVATE station_daemon_plc PkgConfig::MODBUS)
    endif()
  endforeach()
  foreach(t daemon_test_control_socket daemon_test_control_request daemon_test_notify daemon_test_log)
    if(TARGET ${t})
      target_link_libraries(${t} PRIVATE station_daemon_service)
    endif()
  endforeach()
  foreach(t daemon_test_station)
    if(TARGET ${t})
      target_link_libraries(${t} PRIVATE station::daemon)
    endif()
  endforeach()
  # test_study.cpp checks the study's statistics (daemon/gauge_study.h) and runs stationctl study.
  if(TARGET daemon_test_study)
    target_link_libraries(daemon_test_study PRIVATE station_daemon_study)
  endif()
  # test_error.cpp catches every module's error type as station::Error (core/error.h).
  if(TARGET daemon_test_error)
    target_link_libraries(daemon_test_error PRIVATE station::drivers station::measure)
  endif()
endif()

# stationd's integration tests (tests/daemon/test_stationd*.cpp) drive it as a PLC does, with a
# libmodbus client beside the Python and mbpoll ones.
if(TARGET daemon_test_stationd)
  find_package(PkgConfig REQUIRED)
  pkg_check_modules(STATIOND_TEST_MODBUS REQUIRED IMPORTED_TARGET libmodbus)
  foreach(t daemon_test_stationd daemon_test_stationd_faults daemon_test_stationd_signals
            daemon_test_stationd_fault_matrix daemon_test_study daemon_test_stationd_one_camera)
    if(TARGET ${t})
      target_link_libraries(${t} PRIVATE PkgConfig::STATIOND_TEST_MODBUS)
    endif()
  endforeach()
endif()
add_subdirectory(soak)
