// Internals of the target detection (calib/target_detect.h) that its files share: the lattice
// components that labelling assigns to the target's planes, and the image conversion that
// detection and the overlay both start from. Not for use outside calib/target_*.cpp.
#pragma once

#include <utility>
#include <vector>

#include <Eigen/Core>
#include <opencv2/core.hpp>

namespace station::calib::detail {

using Site = std::pair<int, int>;  // lattice coordinates (i, j) of a feature in its component

// One connected grid of features.
struct Component {
  std::vector<int> features;  // indices into the feature list
  std::vector<Site> sites;    // the same order
};

// Step 1 of GridOptions' method (calib/target_detect.h): every lattice component that grows from
// the features, `tolerance` a fraction of the local spacing (GridOptions::lattice_tolerance).
std::vector<Component> grow_lattice(const std::vector<Eigen::Vector2d>& pts, double tolerance);

// Step 2: joins components that are pieces of one plane's grid, and lone features, keeping each
// within the largest grid of the target (short_side x long_side).
void merge_components(std::vector<Component>& comps, const std::vector<Eigen::Vector2d>& pts,
                      int short_side, int long_side);

// Re-expresses a component's sites in the lattice basis along the grid's rows and columns.
void align_basis(Component& c);

// A single-channel 8-bit, 16-bit or float copy of the image; empty for anything else.
cv::Mat single_channel(const cv::Mat& image);

}  // namespace station::calib::detail
