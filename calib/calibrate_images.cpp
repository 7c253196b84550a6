// Calibration from images of the target: detection, calibration, and for dots the perspective
// correction of their centres with the calibrated camera until it settles.
#include "calib/target_detect.h"

#include <algorithm>

#include "calib/perspective_bias.h"

namespace station::calib {

namespace {

DetectionResult detect_named(const cv::Mat& image, const Target& target,
                             const DetectOptions& options, const std::string& name) {
  try {
    return detect_target(image, target, options);
  } catch (const TargetDetectionError& e) {
    throw TargetDetectionError(e.failure(), name + " image: " + e.what(), e.partial(), e.overlay());
  }
}

// Recalibrations after the perspective correction stop when it changes by less than this.
constexpr double kBiasSettledPx = 1e-4;
constexpr int kMaxBiasIterations = 5;

}  // namespace

ImageCalibration calibrate_from_image(const cv::Mat& image, const Target& target,
                                      const RefineOptions& options, const DetectOptions& detect,
                                      const std::string& name) {
  ImageCalibration out;
  out.detection = detect_named(image, target, detect, name);
  const ImageSize size{image.cols, image.rows};
  const Point3List world = out.detection.world(target);
  out.calibration = calibrate_camera(world, out.detection.image(), size, options, name);
  if (target.feature != TargetFeature::kDots) return out;
  Point2List previous = out.detection.image();
  for (int it = 0; it < kMaxBiasIterations; ++it) {
    out.max_bias_px = correct_perspective_bias(out.detection, target, out.calibration.camera);
    const Point2List now = out.detection.image();
    out.calibration = calibrate_camera(world, now, size, options, name);
    ++out.bias_iterations;
    double change = 0.0;
    for (size_t k = 0; k < now.size(); ++k) {
      change = std::max(change, (now[k] - previous[k]).norm());
    }
    previous = now;
    if (change < kBiasSettledPx) break;
  }
  return out;
}

StereoImageCalibration calibrate_from_images(const cv::Mat& left, const cv::Mat& right,
                                             const Target& target, const RefineOptions& options,
                                             const DetectOptions& detect) {
  StereoImageCalibration out;
  out.left = detect_named(left, target, detect, "left");
  out.right = detect_named(right, target, detect, "right");
  for (const auto& p : out.left.points) {
    if (out.right.find(p.id)) out.ids.push_back(p.id);
  }
  const Point3List all = target.points();
  Point3List world;
  for (int id : out.ids) world.push_back(all[id]);
  auto pixels = [&](const DetectionResult& d) {
    Point2List px;
    for (int id : out.ids) px.push_back(d.find(id)->image_px);
    return px;
  };
  const ImageSize ls{left.cols, left.rows}, rs{right.cols, right.rows};
  out.stereo = calibrate_stereo(world, pixels(out.left), pixels(out.right), ls, rs, options);
  if (target.feature != TargetFeature::kDots) return out;
  Point2List prev_l = pixels(out.left), prev_r = pixels(out.right);
  for (int it = 0; it < kMaxBiasIterations; ++it) {
    out.max_bias_px =
        std::max(correct_perspective_bias(out.left, target, out.stereo.left.camera),
                 correct_perspective_bias(out.right, target, out.stereo.right.camera));
    const Point2List l = pixels(out.left), r = pixels(out.right);
    out.stereo = calibrate_stereo(world, l, r, ls, rs, options);
    ++out.bias_iterations;
    double change = 0.0;
    for (size_t k = 0; k < l.size(); ++k) {
      change = std::max({change, (l[k] - prev_l[k]).norm(), (r[k] - prev_r[k]).norm()});
    }
    prev_l = l;
    prev_r = r;
    if (change < kBiasSettledPx) break;
  }
  return out;
}

}  // namespace station::calib
