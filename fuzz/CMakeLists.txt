# fuzz/: libFuzzer targets, one for each input that stationd, stationctl and station-sim read from
# outside (docs/fuzzing.md). Built with STATION_FUZZ=ON (Clang); scripts/fuzz builds and runs them.
#
# Each target is also a CTest test, label `fuzz`: a bounded run from its seed corpus in
# fuzz/corpus/<name>/ (which holds the regression inputs too, so every run replays them). New
# corpus entries go to a directory in the build tree, emptied before each run: libFuzzer writes
# into the first corpus directory it is given, and that is never the repository's. The CTest runs
# are seeded (-seed=1): the same mutations in every run, so that CI's verdict does not depend on
# chance; scripts/fuzz explores with a new seed each time.

# fuzz/targets.txt: each target's -max_len and the executions of its CTest run.
file(STRINGS ${CMAKE_CURRENT_SOURCE_DIR}/targets.txt station_fuzz_lines REGEX "^[a-z_]+ ")
foreach(line IN LISTS station_fuzz_lines)
  string(REPLACE " " ";" fields "${line}")
  list(GET fields 0 name)
  list(GET fields 1 STATION_FUZZ_MAX_LEN_${name})
  list(GET fields 2 STATION_FUZZ_CTEST_RUNS_${name})
endforeach()

set_property(DIRECTORY APPEND PROPERTY CMAKE_CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/targets.txt)

set(STATION_FUZZ_TARGETS "")

function(station_fuzz_target name)
  set(exe fuzz_${name})
  if(NOT DEFINED STATION_FUZZ_MAX_LEN_${name})
    message(FATAL_ERROR "fuzz target ${name} has no line in fuzz/targets.txt: add one")
  endif()
  add_executable(${exe} fuzz_${name}.cpp)
  target_link_libraries(${exe} PRIVATE station::options ${ARGN})
  target_compile_options(${exe} PRIVATE -fsanitize=fuzzer)
  target_link_options(${exe} PRIVATE -fsanitize=fuzzer)
  set(corpus ${CMAKE_CURRENT_SOURCE_DIR}/corpus/${name})
  set(out ${CMAKE_CURRENT_BINARY_DIR}/ctest-corpus/${name})
  set(dict_arg "")
  if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/${name}.dict)
    set(dict_arg "-dict=${CMAKE_CURRENT_SOURCE_DIR}/${name}.dict")
  endif()
  add_test(NAME fuzz.${name}
    COMMAND sh -c "rm -rf \"$1\" && mkdir -p \"$1\" && shift && exec \"$@\"" sh ${out}
            $<TARGET_FILE:${exe}> -seed=1 -runs=${STATION_FUZZ_CTEST_RUNS_${name}} -max_total_time=120
            -timeout=30 -max_len=${STATION_FUZZ_MAX_LEN_${name}} -print_final_stats=1
            -artifact_prefix=${CMAKE_CURRENT_BINARY_DIR}/ctest-artifacts/${name}- ${dict_arg}
            ${out} ${corpus})
  file(MAKE_DIRECTORY ${CMAKE_CURRENT_BINARY_DIR}/ctest-artifacts)
  set_tests_properties(fuzz.${name} PROPERTIES
    LABELS fuzz
    TIMEOUT 300
    # A UBSan report is a finding: it stops the run and fails the test like an ASan one.
    ENVIRONMENT "UBSAN_OPTIONS=halt_on_error=1:print_stacktrace=1;ASAN_OPTIONS=detect_leaks=1")
  set(STATION_FUZZ_TARGETS ${STATION_FUZZ_TARGETS} ${exe} PARENT_SCOPE)
endfunction()

station_fuzz_target(config station_daemon_config)
station_fuzz_target(calib_file station::calib)
station_fuzz_target(target_file station::calib)
station_fuzz_target(rig_file station::sim)
station_fuzz_target(correspondence_csv station::calib)
station_fuzz_target(measure station::calib station::measure opencv_core)
target_compile_definitions(fuzz_measure PRIVATE
  STATION_FUZZ_DATA_DIR="${CMAKE_CURRENT_SOURCE_DIR}/data")
station_fuzz_target(control station_daemon_service)
station_fuzz_target(modbus station_daemon_plc PkgConfig::MODBUS)

# `ninja fuzz`: every target, for scripts/fuzz.
add_custom_target(fuzz DEPENDS ${STATION_FUZZ_TARGETS})
