// The handedness of a calibration's world frame, and the mirror that makes a left-handed one
// right-handed (docs/calibration.md, "Left-handed world frames").
#pragma once

#include <optional>
#include <string_view>

#include <Eigen/Core>

#include "calib/dlt.h"

namespace station::calib {

// With respect to the camera's axes (u right, v down, depth forward). A world frame of the other
// handedness than the camera's has no rotation onto it: only a reflection maps it.
enum class Handedness { kRight, kLeft };

inline std::string_view to_string(Handedness h) {
  return h == Handedness::kLeft ? "left-handed" : "right-handed";
}

inline std::optional<Handedness> parse_handedness(std::string_view name) {
  if (name == "right-handed") return Handedness::kRight;
  if (name == "left-handed") return Handedness::kLeft;
  return std::nullopt;
}

// The world frame a calibration was made in. A right-handed frame is calibrated as it is. A
// left-handed one is calibrated in its mirror, the "calibration frame" with one axis negated,
// where the cameras' rotations stay proper (det +1, as OpenCV and the file expect); the cameras'
// R and t map that frame, and points go back to the user's frame through the same mirror (it is
// its own inverse).
struct WorldFrame {
  Handedness handedness = Handedness::kRight;
  int mirrored_axis = 2;  // 0 x, 1 y, 2 z: the axis negated when left-handed

  bool left_handed() const { return handedness == Handedness::kLeft; }
  char axis_name() const { return "xyz"[mirrored_axis]; }

  // A point or direction of the user's frame in the calibration frame.
  Eigen::Vector3d to_calibration_frame(const Eigen::Vector3d& X) const { return mirror(X); }
  // A point or direction of the calibration frame (a camera's world) in the user's frame.
  Eigen::Vector3d to_user_frame(const Eigen::Vector3d& X) const { return mirror(X); }
  Point3List to_calibration_frame(const Point3List& points) const {
    Point3List out;
    out.reserve(points.size());
    for (const auto& X : points) out.push_back(mirror(X));
    return out;
  }

 private:
  Eigen::Vector3d mirror(const Eigen::Vector3d& X) const {
    Eigen::Vector3d Y = X;
    if (left_handed()) Y[mirrored_axis] = -Y[mirrored_axis];
    return Y;
  }
};

// "x", "y" or "z" to 0, 1 or 2.
inline std::optional<int> parse_axis_name(std::string_view name) {
  if (name == "x") return 0;
  if (name == "y") return 1;
  if (name == "z") return 2;
  return std::nullopt;
}

}  // namespace station::calib
