// Column-wise (or row-wise) stripe centres by a log-domain Gaussian fit around the peak.
#include "measure/stripe_columns.h"

#include <algorithm>
#include <cmath>
#include <limits>

#include <Eigen/Core>

#include "measure/error.h"

namespace station::measure {

ColumnExtractor::ColumnExtractor(const StripeOptions& options) : options_(options) {
  validate(options_);
  if (options_.method != StripeMethod::kColumns && options_.method != StripeMethod::kRows) {
    throw MeasureError("ColumnExtractor needs the stripe method 'columns' or 'rows'");
  }
}

void ColumnExtractor::prepare(cv::Size image_size, int type) {
  const cv::Rect roi = effective_roi(options_, image_size);
  diff_.create(roi.size(), type);
  diff_.setTo(0);
  const int n = std::max(roi.width, roi.height);
  best_.reserve(n);
  arg_.reserve(n);
}

void ColumnExtractor::extract(const cv::Mat& image, const cv::Mat& background, Polylines* out) {
  validate_images(image, background);
  const cv::Rect roi = effective_roi(options_, image.size());
  out->clear();
  stats_ = StripeStats{};
  const cv::Mat raw = image(roi);
  subtract_background_exact(raw, background.empty() ? cv::Mat() : background(roi), &diff_);
  const FrameDepth depth = frame_depth(options_, raw);
  stats_.bit_depth = depth.bits;
  switch (image.depth()) {
    case CV_8U:
      scan<unsigned char>(diff_, raw, depth, out, roi.tl());
      break;
    case CV_16U:
      scan<unsigned short>(diff_, raw, depth, out, roi.tl());
      break;
    default:
      scan<float>(diff_, raw, depth, out, roi.tl());
      break;
  }
  stats_.linked_polylines = out->size();
  cleaner_.clean(options_, out, &stats_);
}

template <typename T>
void ColumnExtractor::scan(const cv::Mat& diff, const cv::Mat& raw, const FrameDepth& depth,
                           Polylines* out, cv::Point offset) {
  const double saturation = depth.saturation;
  const double min_contrast = options_.min_contrast_dn * depth.dn_scale;
  const bool columns = options_.method == StripeMethod::kColumns;
  const int n_along = columns ? diff.cols : diff.rows;
  const int n_across = columns ? diff.rows : diff.cols;
  best_.assign(n_along, -1.0f);
  arg_.assign(n_along, 0);
  // A peak of min_contrast_dn or more lies in an active tile: only those are searched (a row
  // or column whose maximum is elsewhere has no stripe point anyway).
  tiles_.compute(diff, cv::Mat(), min_contrast);
  constexpr int kTile = TileMask::kTile;
  for (int ty = 0; ty < tiles_.tiles_y(); ++ty) {
    const int y0 = ty * kTile;
    const int y1 = std::min(diff.rows, y0 + kTile);
    for (int tx = 0; tx < tiles_.tiles_x(); ++tx) {
      if (!tiles_.active(tx, ty)) continue;
      const int x0 = tx * kTile;
      const int x1 = std::min(diff.cols, x0 + kTile);
      for (int y = y0; y < y1; ++y) {
        const T* p = diff.ptr<T>(y);
        for (int x = x0; x < x1; ++x) {
          const float v = static_cast<float>(p[x]);
          const int a = columns ? x : y;
          // Ties go to the first pixel in scan order, as a full scan would.
          if (v > best_[a] || (v == best_[a] && (columns ? y : x) < arg_[a])) {
            best_[a] = v;
            arg_[a] = columns ? y : x;
          }
        }
      }
    }
  }
  const size_t diff_step = diff.step1();
  const size_t raw_step = raw.step1();
  const T* diff0 = diff.ptr<T>(0);
  const T* raw0 = raw.ptr<T>(0);
  auto value = [&](int a, int k) {
    return static_cast<double>(columns ? diff0[k * diff_step + a] : diff0[a * diff_step + k]);
  };
  auto saturated = [&](int a, int k) {
    return static_cast<double>(columns ? raw0[k * raw_step + a] : raw0[a * raw_step + k]) >=
           saturation;
  };
  const int half = static_cast<int>(std::ceil(options_.width_px)) + 1;
  int last_along = -1000000;
  double last_across = 0.0;
  double slope = 0.0;  // across per along, from the last link
  bool open = false;
  for (int a = 0; a < n_along; ++a) {
    const double peak = best_[a];
    if (peak < min_contrast) continue;
    int lo = arg_[a];
    int hi = lo;
    if (saturated(a, lo)) {
      while (lo > 0 && saturated(a, lo - 1)) --lo;
      while (hi + 1 < n_across && saturated(a, hi + 1)) ++hi;
    }
    const double centre = 0.5 * (lo + hi);
    const int k0 = std::max(0, lo - half);
    const int k1 = std::min(n_across - 1, hi + half);
    // The log of floor + Gaussian is no parabola: take off the local floor, the lower of the
    // means of two samples just outside the window on each side (zero after a laser-off frame,
    // but not without one).
    double side[2] = {0.0, 0.0};
    int side_n[2] = {0, 0};
    for (int k = lo - half - 2; k <= lo - half - 1; ++k) {
      if (k < 0) continue;
      side[0] += value(a, k);
      ++side_n[0];
    }
    for (int k = hi + half + 1; k <= hi + half + 2; ++k) {
      if (k >= n_across) continue;
      side[1] += value(a, k);
      ++side_n[1];
    }
    double floor = std::numeric_limits<double>::infinity();
    for (int s = 0; s < 2; ++s) {
      if (side_n[s] > 0) floor = std::min(floor, side[s] / side_n[s]);
    }
    if (!std::isfinite(floor) || floor < 0.0) floor = 0.0;
    const double top = peak - floor;
    if (top < min_contrast) continue;
    const bool clipped = hi > lo || saturated(a, lo);
    // Weighted least squares on ln v, weights v^2, u = k - centre:
    //  - unclipped: ln v = c0 + c1 u + c2 u^2, a free Gaussian;
    //  - clipped: only the flanks are left, often one sample each for a narrow stripe, so the
    //    Gaussian's sigma is fixed to the expected width (widened by the stripe's local slope
    //    across the scan direction): ln v + u^2 / (2 s^2) = c0 + c1 u. Its centre error is at most
    //    half the flanks' asymmetry times the relative error of s^2, and zero for a symmetric
    //    sampling.
    double inv_2s2 = 0.0;
    if (clipped) {
      const double sigma0 = options_.width_px / 4.0;
      const double s2 = (sigma0 * sigma0 + 1.0 / 12.0) * (1.0 + slope * slope);
      inv_2s2 = 0.5 / s2;
    }
    const double low = clipped ? std::max(0.02 * top, 2.0 * depth.dn_scale) : 0.1 * top;
    // The normal equations' lower triangle (m10 the row 1, column 0 entry) and right-hand side.
    double m00 = 0.0, m10 = 0.0, m11 = 0.0, m20 = 0.0, m21 = 0.0, m22 = 0.0;
    double r0 = 0.0, r1 = 0.0, r2 = 0.0;
    int below = 0, above = 0, count = 0;
    for (int k = k0; k <= k1; ++k) {
      const double v = value(a, k) - floor;
      if (v < low || v <= 0.0 || saturated(a, k)) continue;
      const double u = k - centre;
      const double w = v * v;
      const double u2 = u * u;
      const double lv = std::log(v) + inv_2s2 * u * u;
      const double wu = w * u;
      const double wu2 = w * u2;
      m00 += w;
      m10 += wu;
      m11 += wu * u;
      m20 += wu2;
      m21 += wu2 * u;
      m22 += wu2 * u2;
      r0 += w * lv;
      r1 += wu * lv;
      r2 += wu2 * lv;
      ++count;
      if (k < lo) ++below;
      if (k > hi) ++above;
    }
    double shift, sigma, amplitude;
    if (clipped) {
      // Centred only with unclipped samples on both sides.
      if (below == 0 || above == 0) continue;
      const double det = m00 * m11 - m10 * m10;
      if (!(det > 1e-12 * m00 * m11)) continue;
      const double c[2] = {(m11 * r0 - m10 * r1) / det, (m00 * r1 - m10 * r0) / det};
      shift = c[1] / (2.0 * inv_2s2);
      sigma = std::sqrt(0.5 / inv_2s2);
      amplitude = std::exp(c[0] + c[1] * c[1] / (4.0 * inv_2s2));
    } else {
      if (count < 3) continue;
      Eigen::Matrix3d m;
      m << m00, m10, m20, m10, m11, m21, m20, m21, m22;
      Eigen::Vector3d c;
      if (!solve_spd3(m, Eigen::Vector3d(r0, r1, r2), &c)) continue;
      if (!(c(2) < 0.0)) continue;
      shift = -c(1) / (2.0 * c(2));
      sigma = std::sqrt(-0.5 / c(2));
      amplitude = std::exp(c(0) - c(1) * c(1) / (4.0 * c(2)));
    }
    if (std::abs(shift) > half) continue;
    const double across = centre + shift;

    const int skipped = a - last_along;
    if (!open || skipped > 1 + options_.max_skip ||
        std::abs(across - last_across) > options_.max_step_px * skipped) {
      out->begin_polyline();
      open = true;
      slope = 0.0;
    } else {
      slope = (across - last_across) / skipped;
    }
    StripePoint p;
    p.x = (columns ? a : across) + offset.x;
    p.y = (columns ? across : a) + offset.y;
    p.strength = amplitude / depth.dn_scale;
    p.width = 4.0 * sigma;
    out->push_back(p);
    ++stats_.candidates;
    last_along = a;
    last_across = across;
  }
}

Polylines extract_stripes_columns(const cv::Mat& image, const cv::Mat& background,
                                  const StripeOptions& options) {
  ColumnExtractor extractor(options);
  Polylines out;
  extractor.extract(image, background, &out);
  return out;
}

}  // namespace station::measure
