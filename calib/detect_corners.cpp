// Checkerboard corners: Harris response, sub-pixel refinement and saddle tests.
#include "calib/detect_corners.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <limits>
#include <optional>

#include <Eigen/Dense>
#include <opencv2/imgproc.hpp>

namespace station::calib {

namespace {

// Bilinear grey level at a sub-pixel position inside the image (callers keep clear of the border).
double sample(const cv::Mat& image, double x, double y) {
  const int x0 = static_cast<int>(std::floor(x));
  const int y0 = static_cast<int>(std::floor(y));
  const double fx = x - x0, fy = y - y0;
  const float* r0 = image.ptr<float>(y0);
  const float* r1 = image.ptr<float>(y0 + 1);
  return (1 - fy) * ((1 - fx) * r0[x0] + fx * r0[x0 + 1]) +
         fy * ((1 - fx) * r1[x0] + fx * r1[x0 + 1]);
}

// Median distance from each point to its nearest neighbour: the lattice's shortest step.
double median_nearest_distance(const std::vector<cv::Point2f>& pts) {
  if (pts.size() < 2) return 0.0;
  std::vector<double> d(pts.size(), std::numeric_limits<double>::infinity());
  for (size_t i = 0; i < pts.size(); ++i) {
    for (size_t j = i + 1; j < pts.size(); ++j) {
      const double dist = cv::norm(pts[i] - pts[j]);
      d[i] = std::min(d[i], dist);
      d[j] = std::min(d[j], dist);
    }
  }
  std::nth_element(d.begin(), d.begin() + d.size() / 2, d.end());
  return d[d.size() / 2];
}

// Number of sign changes of the grey level about its mean around a ring, or -1 if the ring has
// too little contrast. Samples within 15% of the contrast of the mean keep the previous sign, so
// that noise on a sector boundary does not count as extra changes.
int ring_sign_changes(const cv::Mat& image, const Eigen::Vector2d& p, double radius,
                      double min_contrast) {
  constexpr int kSamples = 72;
  std::array<double, kSamples> v{};
  for (int k = 0; k < kSamples; ++k) {
    const double a = 2.0 * CV_PI * k / kSamples;
    v[k] = sample(image, p.x() + radius * std::cos(a), p.y() + radius * std::sin(a));
  }
  const auto [lo, hi] = std::minmax_element(v.begin(), v.end());
  const double contrast = *hi - *lo;
  if (contrast < min_contrast) return -1;
  double mean = 0.0;
  for (double x : v) mean += x;
  mean /= kSamples;
  const double dead = 0.15 * contrast;
  std::array<int, kSamples> s{};
  for (int k = 0; k < kSamples; ++k) {
    s[k] = v[k] > mean + dead ? 1 : (v[k] < mean - dead ? -1 : 0);
  }
  int first = -1;
  for (int k = 0; k < kSamples; ++k) {
    if (s[k] != 0) {
      first = k;
      break;
    }
  }
  if (first < 0) return 0;
  int changes = 0;
  int current = s[first];
  for (int step = 1; step <= kSamples; ++step) {
    const int k = (first + step) % kSamples;
    if (s[k] != 0 && s[k] != current) {
      ++changes;
      current = s[k];
    }
  }
  return changes;
}

struct QuadraticFit {
  double det = 0.0;                                      // 4ac - b^2 of a x^2 + b xy + c y^2 + ...
  Eigen::Vector2d stationary = Eigen::Vector2d::Zero();  // where the gradient vanishes
};

// Least-squares quadratic surface over the (2h + 1)^2 window centred on the pixel nearest p.
std::optional<QuadraticFit> fit_quadratic(const cv::Mat& image, const Eigen::Vector2d& p, int h) {
  const int cx = static_cast<int>(std::lround(p.x()));
  const int cy = static_cast<int>(std::lround(p.y()));
  const int n = (2 * h + 1) * (2 * h + 1);
  Eigen::MatrixXd A(n, 6);
  Eigen::VectorXd b(n);
  int row = 0;
  for (int dy = -h; dy <= h; ++dy) {
    for (int dx = -h; dx <= h; ++dx) {
      const double x = dx, y = dy;
      A.row(row) << x * x, x * y, y * y, x, y, 1.0;
      b(row) = image.at<float>(cy + dy, cx + dx);
      ++row;
    }
  }
  const Eigen::VectorXd q = A.colPivHouseholderQr().solve(b);
  QuadraticFit f;
  f.det = 4.0 * q(0) * q(2) - q(1) * q(1);
  Eigen::Matrix2d H;
  H << 2.0 * q(0), q(1), q(1), 2.0 * q(2);
  if (std::abs(H.determinant()) < 1e-12) return std::nullopt;
  f.stationary = H.inverse() * Eigen::Vector2d(-q(3), -q(4)) + Eigen::Vector2d(cx, cy);
  return f;
}

}  // namespace

std::vector<CornerCandidate> find_corners(const cv::Mat& gray, const CornerOptions& options) {
  std::vector<CornerCandidate> out;
  if (gray.empty()) return out;
  CV_Assert(gray.channels() == 1);
  cv::Mat image;
  gray.convertTo(image, CV_32F);
  double image_min = 0.0, image_max = 0.0;
  cv::minMaxLoc(image, &image_min, &image_max);
  if (!(image_max > image_min)) return out;

  cv::Mat response;
  cv::cornerHarris(image, response, options.harris_block_size, options.harris_aperture,
                   options.harris_k);
  double max_response = 0.0;
  cv::minMaxLoc(response, nullptr, &max_response);
  if (!(max_response > 0.0)) return out;
  const int r = std::max(1, options.nms_radius_px);
  cv::Mat dilated;
  cv::dilate(response, dilated,
             cv::getStructuringElement(cv::MORPH_ELLIPSE, cv::Size(2 * r + 1, 2 * r + 1)));
  const double threshold = options.min_response * max_response;
  struct Peak {
    cv::Point2f p;
    float response;
  };
  std::vector<Peak> peaks;
  // Corners whose largest refinement window (15 px) would leave the image are not measured.
  const int border = 20;
  for (int y = border; y < image.rows - border; ++y) {
    const float* R = response.ptr<float>(y);
    const float* D = dilated.ptr<float>(y);
    for (int x = border; x < image.cols - border; ++x) {
      if (R[x] > threshold && R[x] >= D[x]) peaks.push_back({cv::Point2f(x, y), R[x]});
    }
  }
  // Strongest first, and a bound on the work for a cluttered image.
  std::sort(peaks.begin(), peaks.end(),
            [](const Peak& a, const Peak& b) { return a.response > b.response; });
  if (peaks.size() > 4000) peaks.resize(4000);
  std::vector<cv::Point2f> pts;
  std::vector<float> strength;
  const cv::TermCriteria criteria(cv::TermCriteria::COUNT | cv::TermCriteria::EPS, 100, 1e-4);
  {
    // A first refinement with a small window merges the several Harris maxima of one corner, so
    // that the corner spacing, and from it the final window, can be measured.
    std::vector<cv::Point2f> first;
    for (const auto& pk : peaks) first.push_back(pk.p);
    if (first.empty()) return out;
    cv::Mat smooth;
    cv::GaussianBlur(image, smooth, cv::Size(0, 0), 1.0);
    cv::cornerSubPix(smooth, first, cv::Size(3, 3), cv::Size(-1, -1), criteria);
    for (size_t i = 0; i < first.size(); ++i) {
      if (!std::isfinite(first[i].x) || !std::isfinite(first[i].y)) continue;
      const bool seen = std::any_of(pts.begin(), pts.end(), [&](const cv::Point2f& q) {
        return cv::norm(q - first[i]) < 2.0;
      });
      if (seen) continue;
      pts.push_back(first[i]);
      strength.push_back(peaks[i].response);
    }
  }

  int h = options.subpix_half_window_px;
  if (h <= 0) h = static_cast<int>(std::lround(0.25 * median_nearest_distance(pts)));
  h = std::clamp(h, 3, 15);
  // cornerSubPix samples the window by bilinear interpolation, whose error on the sharp centre of
  // an X-junction biases the corner by a few hundredths of a pixel; smoothing in proportion to
  // the window keeps the junction point-symmetric (so unbiased) and makes it smooth enough to
  // interpolate. Measured on exact renders of the paper rig: 0.045 px RMS unsmoothed, 0.02 px
  // with sigma = h / 4.
  const double sigma = std::max(0.8, 0.25 * h);
  cv::Mat smooth;
  cv::GaussianBlur(image, smooth, cv::Size(0, 0), sigma);
  std::vector<cv::Point2f> refined = pts;
  cv::cornerSubPix(smooth, refined, cv::Size(h, h), cv::Size(-1, -1), criteria);

  const double min_contrast = options.min_ring_contrast * (image_max - image_min);
  const double radius = std::max(2.0, options.ring_fraction * h);
  const double margin = std::max(radius, static_cast<double>(h)) + 2.0;
  for (size_t i = 0; i < refined.size(); ++i) {
    const Eigen::Vector2d p(refined[i].x, refined[i].y);
    if (!p.allFinite() || p.x() < margin || p.y() < margin || p.x() > image.cols - 1 - margin ||
        p.y() > image.rows - 1 - margin) {
      continue;
    }
    // cornerSubPix moved a weak peak onto a corner already kept: one corner, once.
    const bool duplicate = std::any_of(out.begin(), out.end(), [&](const CornerCandidate& c) {
      return (c.position_px - p).norm() < 0.5 * h;
    });
    if (duplicate) continue;
    if ((p - Eigen::Vector2d(pts[i].x, pts[i].y)).norm() > h) continue;  // wandered off
    if (ring_sign_changes(image, p, radius, min_contrast) != 4) continue;
    const auto quad = fit_quadratic(smooth, p, h);
    if (!quad || !(quad->det < 0.0) || (quad->stationary - p).norm() > 0.25 * h + 1.0) continue;
    CornerCandidate c;
    c.position_px = p;
    c.response = strength[i];
    c.saddle = quad->det;
    out.push_back(c);
  }
  return out;
}

}  // namespace station::calib
