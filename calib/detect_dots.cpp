// Dot detection: black-hat segmentation, ellipse shape tests and background-corrected moments.
#include "calib/detect_dots.h"

#include <algorithm>
#include <cmath>
#include <optional>

#include <Eigen/Dense>
#include <opencv2/imgproc.hpp>

namespace station::calib {

namespace {

cv::Mat to_float(const cv::Mat& gray) {
  CV_Assert(gray.channels() == 1);
  cv::Mat f;
  gray.convertTo(f, CV_32F);
  return f;
}

// A filled ellipse with the blob's axes grown by `grow` px, drawn into a patch whose top-left
// corner is `origin` in the image (cv::ellipse draws RotatedRects with sub-pixel precision).
void fill_ellipse(cv::Mat& mask, const cv::RotatedRect& e, double grow, cv::Point origin) {
  cv::RotatedRect g(
      e.center - cv::Point2f(static_cast<float>(origin.x), static_cast<float>(origin.y)),
      cv::Size2f(e.size.width + static_cast<float>(2 * grow),
                 e.size.height + static_cast<float>(2 * grow)),
      e.angle);
  cv::ellipse(mask, g, cv::Scalar(255), cv::FILLED, cv::LINE_8);
}

struct MomentCentre {
  Eigen::Vector2d centre = Eigen::Vector2d::Zero();
  double contrast = 0.0;
};

// The background-corrected grey-level moment of one dot (see find_dots). `self` marks the
// blob's own pixels and `binary` every blob's, so that a neighbouring dot in the window rejects
// the dot and one in the background ring is left out of the plane fit.
std::optional<MomentCentre> moment_centre(const cv::Mat& image, const cv::Mat& binary,
                                          const std::vector<cv::Point>& contour,
                                          const cv::RotatedRect& ellipse,
                                          const DotOptions& options) {
  const double outer = options.margin_px + options.ring_px;
  const double half_extent = 0.5 * std::max(ellipse.size.width, ellipse.size.height) + outer + 2;
  const cv::Rect roi(static_cast<int>(std::floor(ellipse.center.x - half_extent)),
                     static_cast<int>(std::floor(ellipse.center.y - half_extent)),
                     static_cast<int>(std::ceil(2 * half_extent)) + 1,
                     static_cast<int>(std::ceil(2 * half_extent)) + 1);
  // A dot cut by the image border has a biased moment.
  if ((roi & cv::Rect(0, 0, image.cols, image.rows)) != roi) return std::nullopt;

  cv::Mat window = cv::Mat::zeros(roi.size(), CV_8U);
  cv::Mat ring = cv::Mat::zeros(roi.size(), CV_8U);
  cv::Mat self = cv::Mat::zeros(roi.size(), CV_8U);
  fill_ellipse(window, ellipse, options.margin_px, roi.tl());
  fill_ellipse(ring, ellipse, outer, roi.tl());
  ring.setTo(0, window);
  cv::drawContours(self, std::vector<std::vector<cv::Point>>{contour}, 0, cv::Scalar(255),
                   cv::FILLED, cv::LINE_8, cv::noArray(), 0, -roi.tl());
  cv::Mat others;
  cv::bitwise_and(binary(roi), ~self, others);
  if (cv::countNonZero(others & window) > 0) return std::nullopt;
  ring.setTo(0, others);

  // Background plane b = c0 + c1 x + c2 y over the ring, coordinates relative to the patch.
  const cv::Mat patch = image(roi);
  Eigen::Matrix3d AtA = Eigen::Matrix3d::Zero();
  Eigen::Vector3d Atb = Eigen::Vector3d::Zero();
  int n_ring = 0;
  for (int y = 0; y < roi.height; ++y) {
    for (int x = 0; x < roi.width; ++x) {
      if (!ring.at<uchar>(y, x)) continue;
      const Eigen::Vector3d a(1.0, x, y);
      AtA += a * a.transpose();
      Atb += a * patch.at<float>(y, x);
      ++n_ring;
    }
  }
  if (n_ring < 12) return std::nullopt;
  const Eigen::Vector3d c = AtA.ldlt().solve(Atb);
  double ring_ss = 0.0;
  for (int y = 0; y < roi.height; ++y) {
    for (int x = 0; x < roi.width; ++x) {
      if (!ring.at<uchar>(y, x)) continue;
      const double r = patch.at<float>(y, x) - (c(0) + c(1) * x + c(2) * y);
      ring_ss += r * r;
    }
  }
  const double sign = options.dark_dots ? 1.0 : -1.0;
  double sw = 0.0, swx = 0.0, swy = 0.0, self_w = 0.0;
  int n_self = 0;
  for (int y = 0; y < roi.height; ++y) {
    for (int x = 0; x < roi.width; ++x) {
      if (!window.at<uchar>(y, x)) continue;
      const double w = sign * (c(0) + c(1) * x + c(2) * y - patch.at<float>(y, x));
      sw += w;
      swx += w * x;
      swy += w * y;
      if (self.at<uchar>(y, x)) {
        self_w += w;
        ++n_self;
      }
    }
  }
  if (n_self == 0 || !(sw > 0.0)) return std::nullopt;
  MomentCentre m;
  m.contrast = self_w / n_self;
  if (!(m.contrast > 0.0)) return std::nullopt;
  if (std::sqrt(ring_ss / n_ring) > options.max_ring_rms * m.contrast) return std::nullopt;
  m.centre = Eigen::Vector2d(roi.x + swx / sw, roi.y + swy / sw);
  return m;
}

}  // namespace

std::vector<DotCandidate> find_dots(const cv::Mat& gray, const DotOptions& options) {
  std::vector<DotCandidate> out;
  if (gray.empty()) return out;
  const cv::Mat image = to_float(gray);

  // Black-hat (closing minus image) keeps the dark features narrower than the kernel and
  // flattens everything broader: the plate, its shading, and the step between the two planes.
  int k =
      options.max_diameter_px > 0 ? options.max_diameter_px : std::min(image.cols, image.rows) / 8;
  k = std::max(k, 15) | 1;
  const cv::Mat kernel = cv::getStructuringElement(cv::MORPH_RECT, cv::Size(k, k));
  cv::Mat feature;
  cv::morphologyEx(image, feature, options.dark_dots ? cv::MORPH_BLACKHAT : cv::MORPH_TOPHAT,
                   kernel);
  double max_feature = 0.0;
  cv::minMaxLoc(feature, nullptr, &max_feature);
  if (!(max_feature > 0.0)) return out;
  cv::Mat feature8;
  feature.convertTo(feature8, CV_8U, 255.0 / max_feature);
  cv::Mat binary;
  cv::threshold(feature8, binary, 0, 255, cv::THRESH_BINARY | cv::THRESH_OTSU);

  std::vector<std::vector<cv::Point>> contours;
  cv::findContours(binary, contours, cv::RETR_EXTERNAL, cv::CHAIN_APPROX_NONE);
  const double max_area = 0.25 * CV_PI * k * k;
  for (const auto& contour : contours) {
    if (contour.size() < 6) continue;
    // Blob area as a pixel count: contourArea of the boundary pixel centres misses half a pixel
    // all round, which matters for the small dots of a distant target.
    const cv::Rect box = cv::boundingRect(contour);
    const double area = cv::contourArea(contour) + 0.5 * cv::arcLength(contour, true) + 1.0;
    if (area < options.min_area_px || area > max_area) continue;
    std::vector<cv::Point> hull;
    cv::convexHull(contour, hull);
    const double hull_area = cv::contourArea(hull) + 0.5 * cv::arcLength(hull, true) + 1.0;
    if (area < options.min_convexity * hull_area) continue;
    const cv::RotatedRect ellipse = cv::fitEllipse(contour);
    const double major = std::max(ellipse.size.width, ellipse.size.height);
    const double minor = std::min(ellipse.size.width, ellipse.size.height);
    if (!(minor > 2.0) || major > options.max_aspect * minor) continue;
    // fitEllipse goes through the boundary pixel centres: grow it by half a pixel to compare.
    const double ellipse_area = 0.25 * CV_PI * (major + 1.0) * (minor + 1.0);
    if (std::abs(area / ellipse_area - 1.0) > options.ellipse_tolerance) continue;
    if (box.width > k || box.height > k) continue;
    const auto m = moment_centre(image, binary, contour, ellipse, options);
    if (!m) continue;
    DotCandidate d;
    d.centre_px = m->centre;
    d.ellipse = ellipse;
    d.area_px = area;
    d.contrast = m->contrast;
    out.push_back(d);
  }
  return out;
}

}  // namespace station::calib
