# stationd: stereo laser-line inspection station.
cmake_minimum_required(VERSION 3.25)
project(stationd VERSION 0.1.0 LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE RelWithDebInfo CACHE STRING "Build type" FORCE)
endif()

option(STATION_SANITIZE "Build with AddressSanitizer and UndefinedBehaviorSanitizer" OFF)
option(STATION_WITH_ARAVIS "Build the Aravis (GigE Vision / USB3 Vision) camera backend" ON)
option(STATION_WITH_V4L2 "Build the V4L2 camera backend" ON)
option(STATION_WITH_GPIOD "Build the libgpiod laser backend" ON)
option(STATION_BUILD_TESTS "Build the tests" ON)
option(STATION_BUILD_BENCH "Build the benchmarks" ON)
option(STATION_FUZZ "Build the libFuzzer targets in fuzz/ (Clang only); instruments every target for coverage" OFF)

# Warnings and sanitizers go on an interface target that every project target links, not on
# global flags, so that imported third-party targets keep their own settings.
add_library(station_options INTERFACE)
add_library(station::options ALIAS station_options)
target_compile_options(station_options INTERFACE -Wall -Wextra -Wpedantic)
target_include_directories(station_options INTERFACE ${PROJECT_SOURCE_DIR})
target_compile_definitions(station_options INTERFACE STATION_VERSION="${PROJECT_VERSION}")
if(STATION_SANITIZE)
  # -fno-sanitize-recover: an undefined-behaviour finding stops the program (and fails its test)
  # instead of printing a line that nobody reads.
  target_compile_options(station_options INTERFACE -fsanitize=address,undefined
                         -fno-sanitize-recover=all -fno-omit-frame-pointer)
  target_link_options(station_options INTERFACE -fsanitize=address,undefined)
endif()
# Options for the numerical libraries only (calib, measure, sim, drivers, tests/support), not for
# the programs' and tests' own files.
add_library(station_numeric_options INTERFACE)
add_library(station::numeric_options ALIAS station_numeric_options)
if(STATION_SANITIZE AND CMAKE_CXX_COMPILER_ID STREQUAL "Clang")
  # Clang's front end puts UBSan's checks (object-size, alignment, null) into every one of
  # Eigen's one-line functions, which then look too big to the inliner: the simulator's ray
  # tracer ran 27 times slower than in the GCC tree, with every 3-vector operation a call. A
  # higher threshold inlines them, checks and all (5 times slower instead of 27). Only where the
  # numbers are computed: on a test file with GoogleTest's macros it nearly triples the compile
  # time and buys nothing (docs/testing.md, "CI's time").
  target_compile_options(station_numeric_options INTERFACE -mllvm -inline-threshold=3000)
endif()
# LLVM's linker where it is installed: GNU ld spends seconds on each test program's debug
# information, lld a fraction of that (docs/testing.md, "CI's time").
include(CheckLinkerFlag)
check_linker_flag(CXX -fuse-ld=lld STATION_HAVE_LLD)
if(STATION_HAVE_LLD)
  target_link_options(station_options INTERFACE -fuse-ld=lld)
endif()
if(STATION_FUZZ)
  if(NOT CMAKE_CXX_COMPILER_ID STREQUAL "Clang")
    message(FATAL_ERROR "STATION_FUZZ=ON needs Clang (libFuzzer): configure with "
                        "-DCMAKE_CXX_COMPILER=clang++-14 (scripts/fuzz does)")
  endif()
  # Coverage feedback for the fuzzers in every library they reach; only fuzz/ links libFuzzer.
  target_compile_options(station_options INTERFACE -fsanitize=fuzzer-no-link)
endif()

find_package(OpenCV 4 REQUIRED COMPONENTS core imgproc imgcodecs calib3d)
find_package(Eigen3 3.3 REQUIRED NO_MODULE)
find_package(Ceres 2 REQUIRED)
find_package(CLI11 REQUIRED)
find_package(nlohmann_json 3 REQUIRED)
find_package(Threads REQUIRED)

add_subdirectory(calib)
add_subdirectory(measure)
add_subdirectory(drivers)
add_subdirectory(sim)

# Every built-in device backend, registered when a program starts (drivers/registry.h): the
# registrars' object files go into each program that links this, so none is dropped.
add_library(station_backends INTERFACE)
add_library(station::backends ALIAS station_backends)
target_sources(station_backends INTERFACE
  $<TARGET_OBJECTS:station_drivers_backends> $<TARGET_OBJECTS:station_sim_backend>)
target_link_libraries(station_backends INTERFACE station_drivers_backends station_sim_backend)

add_subdirectory(daemon)
add_subdirectory(systemd)

if(STATION_BUILD_TESTS OR STATION_BUILD_BENCH)
  add_subdirectory(tests/support)
endif()
if(STATION_BUILD_TESTS)
  enable_testing()
  find_package(GTest REQUIRED)
  add_subdirectory(tests)
endif()
if(STATION_BUILD_BENCH)
  find_package(benchmark REQUIRED)
  add_subdirectory(bench)
endif()
if(STATION_FUZZ)
  enable_testing()
  add_subdirectory(fuzz)
endif()
