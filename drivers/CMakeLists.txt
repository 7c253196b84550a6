# station::drivers: camera, laser and trigger interfaces, stereo capture, hardware backends.
add_library(station_drivers
  backend_options.cpp
  builtin_backends.cpp
  camera.cpp
  capture_cycle.cpp
  error.cpp
  laser.cpp
  laser_safety.cpp
  recording_laser.cpp
  registry.cpp
  station_devices.cpp
  stereo_capture.cpp
)
add_library(station::drivers ALIAS station_drivers)
target_link_libraries(station_drivers PUBLIC station::options opencv_core
                      PRIVATE station::numeric_options)

find_package(PkgConfig REQUIRED)
find_package(Threads REQUIRED)
target_link_libraries(station_drivers PRIVATE Threads::Threads)

# The backends' registrars (STATION_REGISTER_BACKEND): an object library, so that every program
# that links station::backends (CMakeLists.txt at the root) gets all of them.
add_library(station_drivers_backends OBJECT recording_backend.cpp)
target_link_libraries(station_drivers_backends PUBLIC station_drivers)

# Each backend is optional. The definitions are PUBLIC so that tests and the daemon can tell which
# backends a build has without probing the registry.
if(STATION_WITH_ARAVIS)
  pkg_check_modules(ARAVIS REQUIRED IMPORTED_TARGET aravis-0.8)
  target_sources(station_drivers PRIVATE
    aravis/aravis_camera.cpp
    aravis/aravis_connection.cpp
    aravis/aravis_error.cpp
    aravis/gvcp_probe.cpp
  )
  target_sources(station_drivers_backends PRIVATE aravis/aravis_backend.cpp)
  # Imported targets' include directories are SYSTEM: GLib's headers do not trip our warnings.
  target_link_libraries(station_drivers PRIVATE PkgConfig::ARAVIS)
  target_link_libraries(station_drivers_backends PRIVATE PkgConfig::ARAVIS)
  target_compile_definitions(station_drivers PUBLIC STATION_DRIVERS_WITH_ARAVIS=1)
else()
  target_compile_definitions(station_drivers PUBLIC STATION_DRIVERS_WITH_ARAVIS=0)
endif()

if(STATION_WITH_V4L2)
  include(CheckIncludeFileCXX)
  check_include_file_cxx(linux/videodev2.h STATION_HAVE_VIDEODEV2_H)
  if(NOT STATION_HAVE_VIDEODEV2_H)
    message(FATAL_ERROR "STATION_WITH_V4L2 needs linux/videodev2.h (Debian: linux-libc-dev); "
                        "or configure with -DSTATION_WITH_V4L2=OFF")
  endif()
  target_sources(station_drivers PRIVATE
    v4l2/pixel_convert.cpp
    v4l2/v4l2_camera.cpp
  )
  target_sources(station_drivers_backends PRIVATE v4l2/v4l2_backend.cpp)
  target_link_libraries(station_drivers PRIVATE opencv_imgproc)
  target_compile_definitions(station_drivers PUBLIC STATION_DRIVERS_WITH_V4L2=1)
else()
  target_compile_definitions(station_drivers PUBLIC STATION_DRIVERS_WITH_V4L2=0)
endif()

if(STATION_WITH_GPIOD)
  pkg_check_modules(GPIOD REQUIRED IMPORTED_TARGET libgpiod>=1.6)
  target_sources(station_drivers PRIVATE
    gpiod/gpiod_laser.cpp
    gpiod/gpiod_line.cpp
    gpiod/gpiod_trigger_output.cpp
  )
  target_sources(station_drivers_backends PRIVATE gpiod/gpiod_backend.cpp)
  target_link_libraries(station_drivers PRIVATE PkgConfig::GPIOD)
  target_link_libraries(station_drivers_backends PRIVATE PkgConfig::GPIOD)
  target_compile_definitions(station_drivers PUBLIC STATION_DRIVERS_WITH_GPIOD=1)
else()
  target_compile_definitions(station_drivers PUBLIC STATION_DRIVERS_WITH_GPIOD=0)
endif()

# station-capture, the commissioning tool: capture cycles on any backend this build has, the sim
# backend included (station::backends is defined at the root, after sim/).
add_executable(station-capture station_capture_main.cpp)
target_link_libraries(station-capture PRIVATE
  station::drivers station::backends CLI11::CLI11 nlohmann_json::nlohmann_json opencv_imgcodecs)
install(TARGETS station-capture)
