// Epipolar pairing of left stripe points with the right stripe polylines.
#include "measure/pairing.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <numbers>
#include <string>

#include <Eigen/Geometry>
#include <Eigen/SVD>

#include "calib/stereo.h"
#include "measure/error.h"

namespace station::measure {

namespace {

// An angle of the pencil is defined modulo pi (a line has no direction): wrap into [-pi/2, pi/2)
// around the reference.
double wrap_half_turn(double a) {
  a = std::fmod(a + 0.5 * std::numbers::pi, std::numbers::pi);
  if (a < 0.0) a += std::numbers::pi;
  return a - 0.5 * std::numbers::pi;
}

}  // namespace

void validate(const PairingOptions& o) {
  if (!(o.max_gap_px > 0.0)) throw MeasureError("pairing option max_gap_px must be positive");
  if (!(o.min_crossing_angle_deg >= 0.0 && o.min_crossing_angle_deg < 90.0)) {
    throw MeasureError("pairing option min_crossing_angle_deg must be in [0, 90)");
  }
  if (o.max_pairs < 0) throw MeasureError("pairing option max_pairs must not be negative");
  if (o.max_segment_tests < 1) {
    throw MeasureError("pairing option max_segment_tests must be at least 1");
  }
}

namespace {

// The left points that pair() visits: every stride-th, at most options.max_pairs of them.
int visit_stride(int n_left, int max_pairs) {
  return max_pairs > 0 ? std::max(1, (n_left + max_pairs - 1) / max_pairs) : 1;
}

}  // namespace

StereoPairer::StereoPairer(const calib::Camera& left, const calib::Camera& right,
                           const PairingOptions& options)
    : left_(left), right_(right), options_(options) {
  validate(options_);
  F_ = calib::fundamental_matrix(left_, right_);
  const Eigen::JacobiSVD<Eigen::Matrix3d> svd(F_, Eigen::ComputeFullU | Eigen::ComputeFullV);
  u0_ = svd.matrixU().col(0);
  u1_ = svd.matrixU().col(1);
  v0_ = svd.matrixV().col(0);
  v1_ = svd.matrixV().col(1);
  s0_ = svd.singularValues()(0);
  s1_ = svd.singularValues()(1);
  if (!(s1_ > 1e-12 * s0_)) {
    throw MeasureError(
        "pairing: the fundamental matrix of the calibration has rank < 2 (the two cameras "
        "coincide); recalibrate the rig");
  }
  const Eigen::Vector3d e = svd.matrixU().col(2);  // right epipole
  const double w = right_.image_size.empty() ? 4096.0 : right_.image_size.width;
  const double h = right_.image_size.empty() ? 4096.0 : right_.image_size.height;
  if (std::abs(e.z()) > 1e-12) {
    const double ex = e.x() / e.z();
    const double ey = e.y() / e.z();
    const double margin = 0.25 * std::max(w, h);
    epipole_in_view_ = ex > -margin && ex < w + margin && ey > -margin && ey < h + margin;
  }
  reference_angle_ = 0.0;
  reference_angle_ = point_angle(Eigen::Vector2d(0.5 * w, 0.5 * h));
}

double StereoPairer::line_angle(const Eigen::Vector3d& x) const {
  // F x = s0 (v0 . x) u0 + s1 (v1 . x) u1: the line's coordinates in the pencil's basis.
  return wrap_half_turn(std::atan2(s1_ * v1_.dot(x), s0_ * v0_.dot(x)) - reference_angle_);
}

double StereoPairer::point_angle(const Eigen::Vector2d& q) const {
  // The pencil's line c0 u0 + c1 u1 through q: c0 (u0 . q) + c1 (u1 . q) = 0.
  const Eigen::Vector3d qh = q.homogeneous();
  return wrap_half_turn(std::atan2(-u0_.dot(qh), u1_.dot(qh)) - reference_angle_);
}

void StereoPairer::pair(const Polylines& left, const Polylines& right,
                        std::vector<StripePair>* out) {
  out->clear();
  stats_ = PairingStats{};
  prepare(right);
  stats_ = plan(left);
  PairingStats part;
  search(left, 0, 1, out, &part);
  merge(part, &stats_);
}

void StereoPairer::prepare(const Polylines& right) {
  // Right stripe: undistort, take each point's pencil angle, split into monotonic runs.
  right_points_.clear();
  runs_.clear();
  for (int l = 0; l < right.size(); ++l) {
    const auto line = right[l];
    const int base = static_cast<int>(right_points_.size());
    for (const auto& p : line) {
      RightPoint rp;
      rp.distorted = Eigen::Vector2d(p.x, p.y);
      const auto ideal = right_.undistort_pixel(rp.distorted);
      rp.ok = ideal.has_value();
      rp.ideal = ideal.value_or(Eigen::Vector2d::Zero());
      rp.angle = rp.ok ? point_angle(rp.ideal) : 0.0;
      rp.strength = p.strength;
      rp.width = p.width;
      rp.line_begin = base;
      right_points_.push_back(rp);
    }
    const int end = static_cast<int>(right_points_.size());
    for (int k = base; k < end; ++k) right_points_[k].line_end = end;
    int first = base;
    while (first + 1 < end) {
      // A run is broken by a point that cannot be undistorted, or where the angle turns.
      if (!right_points_[first].ok || !right_points_[first + 1].ok) {
        ++first;
        continue;
      }
      const bool increasing = right_points_[first + 1].angle >= right_points_[first].angle;
      int last = first + 1;
      while (last + 1 < end && right_points_[last + 1].ok &&
             ((right_points_[last + 1].angle >= right_points_[last].angle) == increasing)) {
        ++last;
      }
      const double a = right_points_[first].angle;
      const double b = right_points_[last].angle;
      runs_.push_back({first, last, std::min(a, b), std::max(a, b), increasing});
      first = last;  // the turning point starts the next run
    }
  }
}

PairingStats StereoPairer::plan(const Polylines& left) const {
  PairingStats stats;
  const int n_left = left.total_points();
  const int stride = visit_stride(n_left, options_.max_pairs);
  // The work is known before the search: every left point visited meets every run (each run's
  // angle range is tested, then one binary search), or every segment with the epipole in view.
  long long segments = 0;
  for (const auto& run : runs_) segments += run.last - run.first;
  const long long visited = (n_left + stride - 1) / stride;
  const long long per_point = epipole_in_view_ ? segments : static_cast<long long>(runs_.size());
  stats.segment_tests = visited * per_point;
  if (stats.segment_tests > options_.max_segment_tests) {
    throw MeasureError(
        "pairing: " + std::to_string(visited) + " left stripe points against " +
        std::to_string(per_point) + (epipole_in_view_ ? " right segments" : " right runs") +
        " is " + std::to_string(stats.segment_tests) +
        " tests, more than pairing.max_segment_tests " +
        std::to_string(options_.max_segment_tests) +
        ": the stripes are not one laser line (noise, a lamp, reflections); check the images, "
        "or raise the cap");
  }
  return stats;
}

void StereoPairer::merge(const PairingStats& part, PairingStats* total) {
  total->left_points += part.left_points;
  total->undistort_failed += part.undistort_failed;
  total->no_crossing += part.no_crossing;
  total->ambiguous += part.ambiguous;
  total->tangent += part.tangent;
  total->gap += part.gap;
  total->pairs += part.pairs;
  total->segment_tests += part.segment_tests;
}

void StereoPairer::search(const Polylines& left, int part, int parts, std::vector<StripePair>* out,
                          PairingStats* stats) const {
  out->clear();
  *stats = PairingStats{};
  const int n_left = left.total_points();
  const int stride = visit_stride(n_left, options_.max_pairs);
  const long long visited = (n_left + stride - 1) / stride;
  const int first = static_cast<int>(visited * part / parts) * stride;
  const int end = std::min<long long>(n_left, visited * (part + 1) / parts * stride);
  const double min_sin = std::sin(options_.min_crossing_angle_deg * std::numbers::pi / 180.0);
  const auto all_left = left.all_points();
  for (int i = first; i < end; i += stride) {
    ++stats->left_points;
    const Eigen::Vector2d pl(all_left[i].x, all_left[i].y);
    const auto ideal = left_.undistort_pixel(pl);
    if (!ideal) {
      ++stats->undistort_failed;
      continue;
    }
    const Eigen::Vector3d xl = ideal->homogeneous();
    Eigen::Vector3d line = F_ * xl;
    line /= line.head<2>().norm();
    const double angle = line_angle(xl);
    int crossings = 0;
    int segment = -1;
    auto test_segment = [&](int k) {
      const double sa = line.dot(right_points_[k].ideal.homogeneous());
      const double sb = line.dot(right_points_[k + 1].ideal.homogeneous());
      if ((sa <= 0.0 && sb > 0.0) || (sa > 0.0 && sb <= 0.0)) {
        ++crossings;
        segment = k;
      }
    };
    if (epipole_in_view_) {
      for (const auto& run : runs_) {
        for (int k = run.first; k < run.last; ++k) test_segment(k);
      }
    } else {
      for (const auto& run : runs_) {
        if (angle < run.lo || angle > run.hi) continue;
        // Binary search for the segment whose angle interval holds the line's angle.
        int lo = run.first;
        int hi = run.last;
        while (hi - lo > 1) {
          const int mid = (lo + hi) / 2;
          const bool before = run.increasing ? right_points_[mid].angle <= angle
                                             : right_points_[mid].angle >= angle;
          (before ? lo : hi) = mid;
        }
        test_segment(lo);
      }
    }
    if (crossings == 0) {
      ++stats->no_crossing;
      continue;
    }
    if (crossings > 1) {
      ++stats->ambiguous;
      continue;
    }
    const RightPoint& a = right_points_[segment];
    const RightPoint& b = right_points_[segment + 1];
    const Eigen::Vector2d d = b.ideal - a.ideal;
    const double length = d.norm();
    if (length > options_.max_gap_px) {
      ++stats->gap;
      continue;
    }
    if (std::abs(line.head<2>().dot(d)) < min_sin * length) {
      ++stats->tangent;
      continue;
    }
    // The strength and width where the line crosses the chord.
    const double sa = line.dot(a.ideal.homogeneous());
    const double sb = line.dot(b.ideal.homogeneous());
    const double along = sa / (sa - sb);
    out->push_back({pl, crossing(line, segment), all_left[i].strength, all_left[i].width,
                    a.strength + along * (b.strength - a.strength),
                    a.width + along * (b.width - a.width)});
  }
  stats->pairs = static_cast<int>(out->size());
}

Eigen::Vector2d StereoPairer::crossing(const Eigen::Vector3d& line, int k) const {
  const RightPoint& a = right_points_[k];
  const RightPoint& b = right_points_[k + 1];
  const double sa = line.dot(a.ideal.homogeneous());
  const double sb = line.dot(b.ideal.homogeneous());
  const double linear = sa / (sa - sb);
  // The neighbours before and after the segment, reflected where the polyline ends or a point
  // could not be undistorted (the cubic is then a quadratic at that end).
  const auto neighbour = [&](int i, int inner, int outer) {
    const RightPoint& p = right_points_[inner];
    if (i >= p.line_begin && i < p.line_end && right_points_[i].ok) {
      return std::pair{right_points_[i].ideal, right_points_[i].distorted};
    }
    const RightPoint& q = right_points_[outer];
    return std::pair{Eigen::Vector2d(2.0 * p.ideal - q.ideal),
                     Eigen::Vector2d(2.0 * p.distorted - q.distorted)};
  };
  const auto [i0, d0] = neighbour(k - 1, k, k + 1);
  const auto [i3, d3] = neighbour(k + 2, k + 1, k);
  // Catmull-Rom: C(t) = c0 + c1 t + c2 t^2 + c3 t^3 from P0 .. P3, C(0) = P1, C(1) = P2.
  const auto coefficients = [](const Eigen::Vector2d& p0, const Eigen::Vector2d& p1,
                               const Eigen::Vector2d& p2, const Eigen::Vector2d& p3) {
    return std::array<Eigen::Vector2d, 4>{p1, 0.5 * (p2 - p0), p0 - 2.5 * p1 + 2.0 * p2 - 0.5 * p3,
                                          0.5 * (p3 - p0) + 1.5 * (p1 - p2)};
  };
  const auto ci = coefficients(i0, a.ideal, b.ideal, i3);
  const Eigen::Vector2d n = line.head<2>();
  // Newton on line . C(t) = 0 from the chord's crossing; the cubic stays within a fraction of a
  // pixel of the chord, so two or three steps reach rounding.
  double t = linear;
  for (int it = 0; it < 4; ++it) {
    const double f = n.dot(ci[0] + t * (ci[1] + t * (ci[2] + t * ci[3]))) + line.z();
    const double df = n.dot(ci[1] + t * (2.0 * ci[2] + 3.0 * t * ci[3]));
    if (!(std::abs(df) > 1e-12)) break;
    const double step = f / df;
    t -= step;
    if (std::abs(step) < 1e-12) break;
  }
  if (!(t >= 0.0 && t <= 1.0)) t = linear;  // a cubic that leaves the segment: keep the chord
  const auto cd = coefficients(d0, a.distorted, b.distorted, d3);
  return cd[0] + t * (cd[1] + t * (cd[2] + t * cd[3]));
}

std::vector<StripePair> pair_stripes(const calib::Camera& left, const calib::Camera& right,
                                     const Polylines& left_stripes, const Polylines& right_stripes,
                                     const PairingOptions& options, PairingStats* stats) {
  StereoPairer pairer(left, right, options);
  std::vector<StripePair> out;
  pairer.pair(left_stripes, right_stripes, &out);
  if (stats) *stats = pairer.stats();
  return out;
}

}  // namespace station::measure
