# station::measure: laser stripe to diameter (stripe centres, pairing, triangulation, fits).
add_library(station_measure
  calibration_share.cpp
  cylinder_section.cpp
  fit.cpp
  fit_circle_axis.cpp
  fit_cylinder.cpp
  fit_ellipse.cpp
  fit_models.cpp
  grazing_gate.cpp
  pairing.cpp
  pipeline.cpp
  plane.cpp
  robust_least_squares.cpp
  sheet_outliers.cpp
  tilt_bias.cpp
  result.cpp
  stripe_cleaning.cpp
  stripe_columns.cpp
  stripe_curvature.cpp
  stripe_derivatives.cpp
  stripe_levels.cpp
  stripe_local_fit.cpp
  stripe_methods.cpp
  stripe_options.cpp
  stripe_polylines.cpp
  stripe_steger.cpp
  point_precision.cpp
  triangulate_pairs.cpp
)
add_library(station::measure ALIAS station_measure)
target_link_libraries(station_measure
  PUBLIC station::calib station::options opencv_core opencv_imgproc Ceres::ceres
         nlohmann_json::nlohmann_json
  PRIVATE station::numeric_options
          Threads::Threads  # the pipeline's stripe thread (stripe_threads = 2)
)

# The image loops of the stripe stage are written for the vectoriser (and cloned for AVX2 at run
# time); GCC's -O2 cost model ("very cheap") leaves loops of unknown trip count scalar. Check with
# -fopt-info-vec-optimized.
if(CMAKE_CXX_COMPILER_ID STREQUAL "GNU")
  # Vec8 (measure/vector_clones.h) is never passed between a clone and the baseline code.
  target_compile_options(station_measure PRIVATE -Wno-psabi)
  set_source_files_properties(stripe_levels.cpp PROPERTIES COMPILE_OPTIONS "-fvect-cost-model=dynamic")
  # The filter's sums are multiply-adds: contracted to FMA instructions in the x86-64-v3 clone.
  set_source_files_properties(stripe_derivatives.cpp
                              PROPERTIES COMPILE_OPTIONS "-fvect-cost-model=dynamic;-ffp-contract=fast")
endif()
