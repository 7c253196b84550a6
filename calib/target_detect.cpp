// Target detection: the result type and its errors, detect_target (features, then
// identify_target_points in calib/target_labels.cpp), and reading and writing the images.
#include "calib/target_detect.h"

#include <algorithm>
#include <sstream>
#include <utility>

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "calib/image_file.h"
#include "calib/target_detect_detail.h"

namespace station::calib {

std::string_view to_string(DetectionFailure failure) {
  switch (failure) {
    case DetectionFailure::kNone:
      return "none";
    case DetectionFailure::kEmptyImage:
      return "empty image";
    case DetectionFailure::kNoTarget:
      return "no target";
    case DetectionFailure::kIncomplete:
      return "incomplete target";
    case DetectionFailure::kAmbiguous:
      return "ambiguous target";
  }
  return "unknown";
}

const DetectedPoint* DetectionResult::find(int id) const {
  const auto it = std::lower_bound(points.begin(), points.end(), id,
                                   [](const DetectedPoint& p, int i) { return p.id < i; });
  return it != points.end() && it->id == id ? &*it : nullptr;
}

Point3List DetectionResult::world(const Target& target) const {
  const Point3List all = target.points();
  Point3List out;
  out.reserve(points.size());
  for (const auto& p : points) out.push_back(all.at(p.id));
  return out;
}

Point2List DetectionResult::image() const {
  Point2List out;
  out.reserve(points.size());
  for (const auto& p : points) out.push_back(p.image_px);
  return out;
}

TargetDetectionError::TargetDetectionError(DetectionFailure failure, const std::string& message,
                                           DetectionResult partial, cv::Mat overlay)
    : CalibError(message),
      failure_(failure),
      partial_(std::move(partial)),
      overlay_(std::move(overlay)) {}

namespace detail {

// A single-channel 8-bit, 16-bit or float copy of the image; empty for anything else.
cv::Mat single_channel(const cv::Mat& image) {
  if (image.empty()) return {};
  const int depth = image.depth();
  if (depth != CV_8U && depth != CV_16U && depth != CV_32F) return {};
  if (image.channels() == 1) return image;
  cv::Mat gray;
  if (image.channels() == 3) {
    cv::cvtColor(image, gray, cv::COLOR_BGR2GRAY);
  } else if (image.channels() == 4) {
    cv::cvtColor(image, gray, cv::COLOR_BGRA2GRAY);
  }
  return gray;
}

}  // namespace detail

DetectionResult detect_target(const cv::Mat& image, const Target& target,
                              const DetectOptions& options) {
  const cv::Mat gray = detail::single_channel(image);
  if (gray.empty()) {
    DetectionResult empty;
    empty.feature = target.feature;
    std::ostringstream os;
    if (image.empty()) {
      os << "the image is empty (" << image.cols << " x " << image.rows
         << " pixels); check the capture or the image file";
    } else {
      os << "unsupported image type (" << image.channels() << " channels, depth " << image.depth()
         << "); give an 8- or 16-bit grey or colour image";
    }
    empty.diagnostics.failure = DetectionFailure::kEmptyImage;
    empty.diagnostics.summary = os.str();
    throw TargetDetectionError(DetectionFailure::kEmptyImage, os.str(), empty, cv::Mat());
  }
  std::vector<Eigen::Vector2d> features;
  if (target.feature == TargetFeature::kDots) {
    for (const auto& d : find_dots(gray, options.dots)) features.push_back(d.centre_px);
  } else {
    for (const auto& c : find_corners(gray, options.corners)) features.push_back(c.position_px);
  }
  try {
    return identify_target_points(features, target, ImageSize{gray.cols, gray.rows}, options.grid);
  } catch (const TargetDetectionError& e) {
    DetectionResult partial = e.partial();
    partial.diagnostics.summary = e.what();
    cv::Mat overlay = draw_detection_overlay(image, partial);
    throw TargetDetectionError(e.failure(), e.what(), std::move(partial), std::move(overlay));
  }
}

cv::Mat load_target_image(const std::string& path) {
  // The declared size is checked before decoding (calib/image_file.h); the calibration's size is
  // not known yet, so the documented maximum applies. Colour is kept for the overlay.
  return read_image(path, "target image");
}

void save_overlay(const std::string& path, const cv::Mat& overlay) {
  bool ok = false;
  try {
    ok = !overlay.empty() && cv::imwrite(path, overlay);
  } catch (const cv::Exception& e) {
    throw CalibError(path + ": cannot write the overlay image (" + e.what() + ")");
  }
  if (!ok) {
    throw CalibError(path +
                     ": cannot write the overlay image; check that the directory exists "
                     "and is writable, and that the name ends in .png");
  }
}

}  // namespace station::calib
