# The test-support library: child processes, private network namespaces and the fake camera
# harness that the tests and benchmarks share. Test code, never linked into a product.
add_library(station_test_support
  child_process.cpp
  private_netns.cpp
)
target_link_libraries(station_test_support PUBLIC station::options station::drivers
                      PRIVATE station::numeric_options)
if(STATION_WITH_ARAVIS)
  target_sources(station_test_support PRIVATE fake_gv_camera.cpp)
endif()
