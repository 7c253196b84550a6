# daemon/: stationd's library, in parts that build and test on their own, and the programs stationd
# and stationctl that sit above it.
find_package(PkgConfig REQUIRED)
find_package(Threads REQUIRED)
find_package(tomlplusplus REQUIRED)
find_package(SQLite3 REQUIRED)
pkg_check_modules(MODBUS REQUIRED IMPORTED_TARGET GLOBAL libmodbus)
pkg_check_modules(SYSTEMD REQUIRED IMPORTED_TARGET libsystemd)

# The configuration file (TOML) and its validation.
add_library(station_daemon_config config.cpp config_fields.cpp config_json.cpp config_schema.cpp)
target_link_libraries(station_daemon_config
  PUBLIC station::options station::measure station::drivers nlohmann_json::nlohmann_json
  PRIVATE tomlplusplus::tomlplusplus)

# The result store (SQLite, WAL): every result committed before the PLC is told it is valid.
add_library(station_daemon_store result_store.cpp)
target_link_libraries(station_daemon_store
  PUBLIC station::options station::measure
  PRIVATE SQLite::SQLite3 nlohmann_json::nlohmann_json)

# The PLC link: the register map, the handshake and the Modbus TCP / RTU server.
add_library(station_daemon_plc
  plc_registers.cpp
  plc_link.cpp
  modbus_connections.cpp
  modbus_reply.cpp
  modbus_request.cpp
  modbus_server.cpp
)
target_link_libraries(station_daemon_plc
  PUBLIC station::options station::measure Threads::Threads
  PRIVATE PkgConfig::MODBUS)

# The service's plumbing: control socket (server and client), sd_notify, logging.
add_library(station_daemon_service control_socket.cpp control_request.cpp notify.cpp log.cpp)
target_link_libraries(station_daemon_service
  PUBLIC station::options nlohmann_json::nlohmann_json Threads::Threads
  PRIVATE PkgConfig::SYSTEMD)

# Calibration reports as JSON and text, for stationctl and for stationd's online calibration.
add_library(station_daemon_report report.cpp)
target_link_libraries(station_daemon_report
  PUBLIC station::options station::calib nlohmann_json::nlohmann_json)

# The station: state, the measurement cycle, calibration on request; everything above joined.
add_library(station_daemon
  station.cpp
  station_calibrate.cpp
  station_control.cpp
  station_devices.cpp
  station_jobs.cpp
  station_status.cpp
)
add_library(station::daemon ALIAS station_daemon)
target_link_libraries(station_daemon
  PUBLIC station_daemon_config station_daemon_store station_daemon_plc station_daemon_service
         station_daemon_report station::calib station::measure station::drivers station::sim station::backends
  PRIVATE opencv_imgcodecs opencv_imgproc)

# The type-1 gauge study's statistics (Cg, Cgk, the bias's t-test) for `stationctl study`.
add_library(station_daemon_study gauge_study.cpp)
target_link_libraries(station_daemon_study PUBLIC station::options PRIVATE Eigen3::Eigen)

add_executable(stationd stationd_main.cpp)
target_link_libraries(stationd PRIVATE station::daemon CLI11::CLI11)
install(TARGETS stationd)

add_executable(stationctl
  cmd_calibrate.cpp
  cmd_history.cpp
  cmd_measure.cpp
  cmd_online.cpp
  cmd_study.cpp
  cmd_triangulate.cpp
  stationctl_main.cpp
)
target_link_libraries(stationctl PRIVATE
  station::calib station::measure station_daemon_store station_daemon_service station_daemon_config
  station_daemon_report station_daemon_study
  CLI11::CLI11 nlohmann_json::nlohmann_json station::options opencv_imgcodecs opencv_imgproc)
install(TARGETS stationctl)
