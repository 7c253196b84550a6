# systemd/: the unit, sysusers and tmpfiles snippets, the configs; install rules.
# Everything here installs as the component "service" (cmake --install BUILD --component service);
# the programs' own install(TARGETS) rules are beside them.
include(GNUInstallDirs)
find_package(PkgConfig QUIET)

# The unit's directory: the distribution's (pkg-config systemd) for a /usr install; else
# lib/systemd/system under the prefix, which systemd searches too (/usr/local/lib/systemd/system)
# and which follows `cmake --install --prefix`. -DSTATION_SYSTEMD_UNIT_DIR=... overrides.
if(NOT STATION_SYSTEMD_UNIT_DIR)
  set(STATION_SYSTEMD_UNIT_DIR lib/systemd/system)
  if(PKG_CONFIG_FOUND AND CMAKE_INSTALL_PREFIX STREQUAL "/usr")
    pkg_get_variable(station_pc_unit_dir systemd systemdsystemunitdir)
    if(station_pc_unit_dir)
      set(STATION_SYSTEMD_UNIT_DIR ${station_pc_unit_dir})
    endif()
  endif()
endif()

# /etc/stationd for a /usr install (GNUInstallDirs), <prefix>/etc/stationd otherwise; the unit's
# ExecStart names the same file.
set(STATION_CONFIG_DIR ${CMAKE_INSTALL_FULL_SYSCONFDIR}/stationd)
set(STATION_CONFIG_FILE ${STATION_CONFIG_DIR}/stationd.toml)
configure_file(stationd.service.in ${CMAKE_CURRENT_BINARY_DIR}/stationd.service @ONLY)

install(FILES ${CMAKE_CURRENT_BINARY_DIR}/stationd.service
  DESTINATION ${STATION_SYSTEMD_UNIT_DIR} COMPONENT service)
install(FILES sysusers.conf DESTINATION lib/sysusers.d
  RENAME stationd.conf COMPONENT service)
install(FILES tmpfiles.conf DESTINATION lib/tmpfiles.d RENAME stationd.conf COMPONENT service)

# The calibration target the product ships (the seed paper's two-plane dot target), for
# calibration.target_file and for printing; the built-in default is the same target.
install(FILES target.yaml DESTINATION ${CMAKE_INSTALL_DATADIR}/stationd COMPONENT service)

if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/stationd.toml)
  # The shipped default, for reference and for `diff` after an upgrade.
  install(FILES stationd.toml DESTINATION ${CMAKE_INSTALL_DATADIR}/stationd COMPONENT service)
  # The site's file is the station's own once edited: installed only where none is there yet,
  # as a package manager treats a configuration file.
  install(CODE "
    set(station_config \"\$ENV{DESTDIR}${STATION_CONFIG_FILE}\")
    if(EXISTS \"\${station_config}\")
      message(STATUS \"Keeping: \${station_config} (the shipped default is in \${CMAKE_INSTALL_PREFIX}/${CMAKE_INSTALL_DATADIR}/stationd)\")
    else()
      # file(INSTALL) puts DESTDIR in front of the destination itself.
      file(INSTALL DESTINATION \"${STATION_CONFIG_DIR}\" TYPE FILE
        FILES \"${CMAKE_CURRENT_SOURCE_DIR}/stationd.toml\")
    endif()" COMPONENT service)
endif()
install(FILES stationd.sim.toml DESTINATION ${CMAKE_INSTALL_DATADIR}/stationd COMPONENT service)

file(GLOB station_docs CONFIGURE_DEPENDS ${PROJECT_SOURCE_DIR}/docs/*.md)
install(FILES ${station_docs} DESTINATION ${CMAKE_INSTALL_DOCDIR} COMPONENT service)
