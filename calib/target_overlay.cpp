// Overlays of a detection: candidates, identified points and residuals drawn on the image.
#include "calib/target_detect.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <sstream>
#include <string>

#include <opencv2/imgproc.hpp>

#include "calib/target_detect_detail.h"

namespace station::calib {

namespace {

// An 8-bit BGR copy for drawing, grey levels stretched from the image's own range for deep images.
cv::Mat to_bgr8(const cv::Mat& image) {
  const cv::Mat gray = detail::single_channel(image);
  if (gray.empty()) return {};
  cv::Mat g8;
  if (gray.depth() == CV_8U) {
    g8 = gray;
  } else {
    double lo = 0.0, hi = 0.0;
    cv::minMaxLoc(gray, &lo, &hi);
    const double scale = hi > lo ? 255.0 / (hi - lo) : 1.0;
    gray.convertTo(g8, CV_8U, scale, -lo * scale);
  }
  cv::Mat bgr;
  cv::cvtColor(g8, bgr, cv::COLOR_GRAY2BGR);
  return bgr;
}

constexpr int kShift = 4;  // sub-pixel drawing: coordinates in 1/16 px
cv::Point fixed(const Eigen::Vector2d& p) {
  return cv::Point(static_cast<int>(std::lround(p.x() * (1 << kShift))),
                   static_cast<int>(std::lround(p.y() * (1 << kShift))));
}

const cv::Scalar kPlaneColours[] = {{60, 220, 60}, {230, 200, 40}, {220, 80, 220}, {40, 200, 240}};

}  // namespace

cv::Mat draw_detection_overlay(const cv::Mat& image, const DetectionResult& detection,
                               const Point2List& residuals_px, double residual_scale) {
  cv::Mat out = to_bgr8(image);
  if (out.empty()) return out;
  const double scale = std::max(1.0, std::min(out.cols, out.rows) / 1000.0);
  const int thick = static_cast<int>(std::lround(scale));
  for (size_t k = 0; k < detection.candidates_px.size(); ++k) {
    const bool in_grid =
        k < detection.candidate_component.size() && detection.candidate_component[k] >= 0;
    cv::circle(out, fixed(detection.candidates_px[k]), static_cast<int>(6 * scale * (1 << kShift)),
               in_grid ? cv::Scalar(0, 140, 255) : cv::Scalar(160, 160, 160), thick, cv::LINE_AA,
               kShift);
  }
  for (size_t k = 0; k < detection.points.size(); ++k) {
    const DetectedPoint& p = detection.points[k];
    const cv::Scalar colour = kPlaneColours[std::max(0, p.plane) % 4];
    const Eigen::Vector2d q = p.image_px;
    const double arm = 5 * scale;
    cv::line(out, fixed(q - Eigen::Vector2d(arm, 0)), fixed(q + Eigen::Vector2d(arm, 0)), colour,
             thick, cv::LINE_AA, kShift);
    cv::line(out, fixed(q - Eigen::Vector2d(0, arm)), fixed(q + Eigen::Vector2d(0, arm)), colour,
             thick, cv::LINE_AA, kShift);
    cv::putText(out, std::to_string(p.id),
                cv::Point(static_cast<int>(q.x() + 6 * scale), static_cast<int>(q.y() - 6 * scale)),
                cv::FONT_HERSHEY_SIMPLEX, 0.35 * scale, colour, thick, cv::LINE_AA);
    if (k < residuals_px.size() && residuals_px[k].allFinite()) {
      cv::arrowedLine(out, fixed(q), fixed(q + residual_scale * residuals_px[k]),
                      cv::Scalar(40, 40, 255), thick, cv::LINE_AA, kShift, 0.2);
    }
  }
  std::string text = detection.diagnostics.summary;
  if (!residuals_px.empty()) {
    std::ostringstream os;
    os << text << "; residuals x" << residual_scale;
    text = os.str();
  }
  if (!text.empty()) {
    const double font = 0.5 * scale;
    int baseline = 0;
    const cv::Size size = cv::getTextSize(text, cv::FONT_HERSHEY_SIMPLEX, font, thick, &baseline);
    cv::rectangle(out, cv::Rect(0, 0, std::min(out.cols, size.width + 12), size.height + 14),
                  cv::Scalar(0, 0, 0), cv::FILLED);
    const bool failed = detection.diagnostics.failure != DetectionFailure::kNone;
    cv::putText(out, text, cv::Point(6, size.height + 6), cv::FONT_HERSHEY_SIMPLEX, font,
                failed ? cv::Scalar(60, 60, 255) : cv::Scalar(255, 255, 255), thick, cv::LINE_AA);
  }
  return out;
}

cv::Mat draw_detection_overlay(const cv::Mat& image, const DetectionResult& detection,
                               const Target& target, const Camera& camera, double residual_scale) {
  const Point3List world = target.points();
  Point2List res;
  res.reserve(detection.points.size());
  for (const auto& p : detection.points) {
    const auto q = camera.project(world.at(p.id));
    res.push_back(q ? Eigen::Vector2d(*q - p.image_px)
                    : Eigen::Vector2d::Constant(std::numeric_limits<double>::quiet_NaN()));
  }
  return draw_detection_overlay(image, detection, res, residual_scale);
}

}  // namespace station::calib
