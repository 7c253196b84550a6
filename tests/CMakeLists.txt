add_subdirectory(calib)
