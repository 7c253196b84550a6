// Stereo points that a camera sees at a grazing angle, dropped after a first fit.
#pragma once

#include <limits>
#include <vector>

#include <Eigen/Core>

#include "calib/camera.h"
#include "calib/dlt.h"
#include "measure/tilt_bias.h"

namespace station::measure {

// Where a camera sees the part's surface nearly edge-on (towards the outline of the part in its
// image) the stripe's image is pressed against the outline and foreshortened along the stripe,
// and its centres err by up to 0.02 px on the simulator's renders (docs/measurement.md, "Tilt
// bias"). Those points sit at the end of the arc, where the free fits lean on them most: an error
// of +0.004 mm outward over the last 6 degrees of arc (which the simulator's renderer made itself
// before 2026-12-25) moves the free ellipse's a + b by +0.034 mm and its centre by 0.025 mm
// (docs/measurement.md, "Fits"). With max_view_angle_deg below 90 the pipeline drops each stereo
// point where the surface of the part as a first fit found it turns further than that from either
// camera (the angle between the surface normal and the direction to the camera's centre), and fits
// again. Off (90) by default: on the paper rig the points it drops are also those that pin the
// ellipse's eccentricity best (docs/measurement.md, "Grazing views").
struct GrazingGateOptions {
  double max_view_angle_deg = 90.0;
  bool enabled() const { return max_view_angle_deg < 90.0; }
};

// Throws MeasureError naming grazing.max_view_angle_deg when it is not in (0, 90].
void validate(const GrazingGateOptions& options);

struct GrazingGateStats {
  int dropped = 0;
  // The largest view angle among the points looked at (either camera), degrees; NaN when none.
  double max_view_angle_deg = std::numeric_limits<double>::quiet_NaN();
};

// The larger of the two cameras' view angles at the surface point of `part` radially nearest
// `point` (world mm), degrees: the angle between the outward normal there and the direction to
// the camera's centre (over 90: the camera looks at the back of the surface). NaN on the axis.
double view_angle_deg(const PartCylinder& part, const calib::Camera& left,
                      const calib::Camera& right, const Eigen::Vector3d& point);

// Drops the points (with `to_world` added: where the cameras saw them) whose view_angle_deg
// exceeds the option, and the entries of the parallel lists (each ignored when null or not the
// points' length).
GrazingGateStats drop_grazing(const GrazingGateOptions& options, const PartCylinder& part,
                              const calib::Camera& left, const calib::Camera& right,
                              const Eigen::Vector3d& to_world, calib::Point3List* points,
                              std::vector<int>* parallel_ints, std::vector<double>* parallel);

}  // namespace station::measure
