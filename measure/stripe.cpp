// Stripe polylines, background subtraction and the cleaning shared by the extractors.
#include "measure/stripe.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <numbers>
#include <numeric>
#include <sstream>

#include <opencv2/core.hpp>

#include "measure/error.h"

namespace station::measure {

void Polylines::clear() {
  points_.clear();
  starts_.clear();
}

void Polylines::reserve(int points, int polylines) {
  points_.reserve(points);
  starts_.reserve(polylines);
}

void Polylines::begin_polyline() { starts_.push_back(static_cast<int>(points_.size())); }

void Polylines::push_back(const StripePoint& p) {
  if (starts_.empty()) begin_polyline();
  points_.push_back(p);
}

void Polylines::end_polyline(int min_points) {
  if (starts_.empty()) return;
  if (static_cast<int>(points_.size()) - starts_.back() < min_points) {
    points_.resize(starts_.back());
    starts_.pop_back();
  }
}

std::span<const StripePoint> Polylines::operator[](int i) const {
  const int end = i + 1 < size() ? starts_[i + 1] : total_points();
  return std::span<const StripePoint>(points_.data() + starts_[i], end - starts_[i]);
}

std::span<StripePoint> Polylines::operator[](int i) {
  const int end = i + 1 < size() ? starts_[i + 1] : total_points();
  return std::span<StripePoint>(points_.data() + starts_[i], end - starts_[i]);
}

double Polylines::length_px(int i) const {
  const auto line = (*this)[i];
  double length = 0.0;
  for (size_t k = 1; k < line.size(); ++k) {
    length += std::hypot(line[k].x - line[k - 1].x, line[k].y - line[k - 1].y);
  }
  return length;
}

void Polylines::assign(const Polylines& other) {
  points_.assign(other.points_.begin(), other.points_.end());
  starts_.assign(other.starts_.begin(), other.starts_.end());
}

void Polylines::swap(Polylines& other) noexcept {
  points_.swap(other.points_);
  starts_.swap(other.starts_);
}

std::string_view to_string(StripeMethod method) {
  switch (method) {
    case StripeMethod::kSteger:
      return "steger";
    case StripeMethod::kColumns:
      return "columns";
    case StripeMethod::kRows:
      return "rows";
  }
  return "steger";
}

std::optional<StripeMethod> parse_stripe_method(std::string_view name) {
  if (name == "steger") return StripeMethod::kSteger;
  if (name == "columns") return StripeMethod::kColumns;
  if (name == "rows") return StripeMethod::kRows;
  return std::nullopt;
}

namespace {

void require(bool ok, const char* field, const char* what) {
  if (!ok) throw MeasureError(std::string("stripe option ") + field + " " + what);
}

}  // namespace

void validate(const StripeOptions& o) {
  require(o.width_px > 0.0 && o.width_px < 100.0, "width_px", "must be in (0, 100) px");
  require(o.sigma_px >= 0.0 && o.sigma_px < 50.0, "sigma_px",
          "must be 0 (automatic) or in (0, 50)");
  require(o.psf_sigma_px >= 0.0 && o.psf_sigma_px < 20.0, "psf_sigma_px",
          "must be in [0, 20) px (0: a lens that does not blur)");
  require(o.min_contrast_dn > 0.0, "min_contrast_dn", "must be positive");
  require(o.start_contrast_dn >= o.min_contrast_dn, "start_contrast_dn",
          "must be at least min_contrast_dn");
  require(o.bit_depth == 0 || (o.bit_depth >= 8 && o.bit_depth <= 16), "bit_depth",
          "must be 0 (from each frame) or 8 to 16 bits");
  require(o.saturation_dn >= 0.0, "saturation_dn", "must be 0 (from the image depth) or positive");
  require(o.roi.width >= 0 && o.roi.height >= 0, "roi", "must have a non-negative size");
  require(o.min_length_px >= 0.0, "min_length_px", "must not be negative");
  require(o.max_polylines >= 1, "max_polylines", "must be at least 1");
  require(o.max_gap_px >= 0.0 && o.max_gap_px <= 100.0, "max_gap_px", "must be in [0, 100] px");
  require(o.max_join_angle_deg >= 0.0 && o.max_join_angle_deg <= 90.0, "max_join_angle_deg",
          "must be in [0, 90]");
  require(o.smooth_half_window >= 2, "smooth_half_window", "must be at least 2");
  require(o.max_smooth_residual_px > 0.0, "max_smooth_residual_px", "must be positive");
  require(o.trim_ends_px >= 0.0, "trim_ends_px", "must not be negative");
  require(o.max_step_px > 0.0, "max_step_px", "must be positive");
  require(o.max_skip >= 0, "max_skip", "must not be negative");
  require(o.max_candidates >= 1, "max_candidates", "must be at least 1");
  require(o.max_linked_polylines >= 1, "max_linked_polylines", "must be at least 1");
  require(o.max_join_candidates >= 0, "max_join_candidates", "must not be negative");
}

void validate_images(const cv::Mat& image, const cv::Mat& background) {
  if (image.empty()) throw MeasureError("stripe extraction: the image is empty");
  const int depth = image.depth();
  if (image.channels() != 1 || (depth != CV_8U && depth != CV_16U && depth != CV_32F)) {
    throw MeasureError(
        "stripe extraction: the image must have one channel of 8-bit, 16-bit or float pixels; "
        "convert colour frames to grey first");
  }
  if (!background.empty() &&
      (background.size() != image.size() || background.type() != image.type())) {
    std::ostringstream os;
    os << "stripe extraction: the laser-off frame (" << background.cols << "x" << background.rows
       << ") must have the size and pixel type of the laser-on frame (" << image.cols << "x"
       << image.rows << "); capture both with the same camera settings";
    throw MeasureError(os.str());
  }
}

void subtract_background(const cv::Mat& on, const cv::Mat& off, cv::Mat* out) {
  validate_images(on, off);
  if (off.empty()) {
    on.convertTo(*out, CV_32F);
    return;
  }
  cv::subtract(on, off, *out, cv::noArray(), CV_32F);
  cv::max(*out, 0.0, *out);
}

void subtract_background_exact(const cv::Mat& on, const cv::Mat& off, cv::Mat* diff) {
  if (off.empty()) {
    *diff = on;
    return;
  }
  // cv::subtract saturates 8- and 16-bit results at zero, so these stay exact integers.
  cv::subtract(on, off, *diff);
  if (on.depth() == CV_32F) cv::max(*diff, 0.0, *diff);
}

FrameDepth frame_depth(const StripeOptions& options, const cv::Mat& image) {
  FrameDepth d;
  if (image.depth() == CV_32F) {
    d.bits = 0;
    d.saturation = options.saturation_dn > 0.0 ? options.saturation_dn
                                               : std::numeric_limits<double>::infinity();
    return d;
  }
  if (image.depth() == CV_8U) {
    if (options.bit_depth > 8) {
      std::ostringstream os;
      os << "stripe option bit_depth " << options.bit_depth
         << " does not fit an 8-bit frame; set bit_depth to 0 (from each frame) or 8, or capture "
            "in the camera's deeper pixel format";
      throw MeasureError(os.str());
    }
    d.bits = 8;
  } else {
    double brightest = 0.0;
    cv::minMaxLoc(image, nullptr, &brightest);
    if (options.bit_depth > 0) {
      d.bits = options.bit_depth;
      if (brightest > (1 << d.bits) - 1) {
        std::ostringstream os;
        os << "stripe: the laser-on frame has pixels up to " << brightest << " DN, more than "
           << ((1 << d.bits) - 1) << " of the stripe option bit_depth " << d.bits
           << "; set bit_depth to the camera's pixel format, or 0 (from each frame)";
        throw MeasureError(os.str());
      }
    } else {
      d.bits = 16;
      for (int bits : {10, 12, 14}) {
        if (brightest <= (1 << bits) - 1) {
          d.bits = bits;
          break;
        }
      }
    }
  }
  const double max_dn = (1 << d.bits) - 1;
  d.dn_scale = max_dn / 255.0;
  d.saturation = options.saturation_dn > 0.0 ? options.saturation_dn * d.dn_scale : max_dn;
  return d;
}

cv::Rect effective_roi(const StripeOptions& options, cv::Size image_size) {
  const cv::Rect full(0, 0, image_size.width, image_size.height);
  if (options.roi.empty()) return full;
  const cv::Rect roi = options.roi & full;
  if (roi.width < 8 || roi.height < 8) {
    std::ostringstream os;
    os << "stripe ROI (" << options.roi.x << ", " << options.roi.y << ", " << options.roi.width
       << " x " << options.roi.height << ") leaves less than 8 x 8 px of the " << image_size.width
       << " x " << image_size.height << " image; fix the ROI in the configuration";
    throw MeasureError(os.str());
  }
  return roi;
}

// ---------------------------------------------------------------------------------------------

namespace {

struct EndGeometry {
  double x, y;    // the end point
  double tx, ty;  // unit tangent pointing out of the polyline
};

EndGeometry end_geometry(std::span<const StripePoint> line, bool back) {
  const int n = static_cast<int>(line.size());
  const int k = std::min(5, n - 1);
  const StripePoint& end = back ? line[n - 1] : line[0];
  const StripePoint& inner = back ? line[n - 1 - k] : line[k];
  double tx = end.x - inner.x;
  double ty = end.y - inner.y;
  const double norm = std::hypot(tx, ty);
  if (norm > 0.0) {
    tx /= norm;
    ty /= norm;
  }
  return {end.x, end.y, tx, ty};
}

int find_root(std::vector<int>& group, int i) {
  while (group[i] != i) {
    group[i] = group[group[i]];
    i = group[i];
  }
  return i;
}

}  // namespace

namespace {

template <typename T>
bool any_at_least(const cv::Mat& row, int x0, int x1, double threshold) {
  const T* p = row.ptr<T>(0);
  for (int x = x0; x < x1; ++x) {
    if (p[x] >= threshold) return true;
  }
  return false;
}

}  // namespace

void TileMask::compute(const cv::Mat& diff, double threshold) {
  const int w = diff.cols;
  const int h = diff.rows;
  tiles_x_ = (w + kTile - 1) / kTile;
  tiles_y_ = (h + kTile - 1) / kTile;
  active_.assign(tiles_x_ * tiles_y_, 0);
  const int full_bands = h / kTile;
  for (int part = 0; part < 2; ++part) {
    const int bands = part == 0 ? full_bands : (h % kTile != 0 ? 1 : 0);
    const int rows = part == 0 ? kTile : h % kTile;
    if (bands == 0) continue;
    const int y0 = part == 0 ? 0 : full_bands * kTile;
    // Row k of every band at once: a header with a stride of kTile image rows.
    auto band_rows = [&](int k) {
      return cv::Mat(bands, w, diff.type(), const_cast<uchar*>(diff.ptr(y0 + k)),
                     diff.step[0] * kTile);
    };
    band_rows(0).copyTo(row_max_);
    for (int k = 1; k < rows; ++k) cv::max(row_max_, band_rows(k), row_max_);
    for (int b = 0; b < bands; ++b) {
      const int ty = (part == 0 ? 0 : full_bands) + b;
      const cv::Mat row = row_max_.row(b);
      for (int tx = 0; tx < tiles_x_; ++tx) {
        const int x0 = tx * kTile;
        const int x1 = std::min(w, x0 + kTile);
        bool lit = false;
        switch (diff.depth()) {
          case CV_8U:
            lit = any_at_least<unsigned char>(row, x0, x1, threshold);
            break;
          case CV_16U:
            lit = any_at_least<unsigned short>(row, x0, x1, threshold);
            break;
          default:
            lit = any_at_least<float>(row, x0, x1, threshold);
            break;
        }
        active_[ty * tiles_x_ + tx] = lit ? 1 : 0;
      }
    }
  }
}

bool solve_spd3(const double m[3][3], const double r[3], double c[3]) {
  // m = L L^T.
  const double l00 = m[0][0];
  if (!(l00 > 0.0)) return false;
  const double a = std::sqrt(l00);
  const double b = m[1][0] / a;
  const double d = m[2][0] / a;
  const double e2 = m[1][1] - b * b;
  if (!(e2 > 1e-12 * m[1][1])) return false;
  const double e = std::sqrt(e2);
  const double f = (m[2][1] - d * b) / e;
  const double g2 = m[2][2] - d * d - f * f;
  if (!(g2 > 1e-12 * m[2][2])) return false;
  const double g = std::sqrt(g2);
  const double y0 = r[0] / a;
  const double y1 = (r[1] - b * y0) / e;
  const double y2 = (r[2] - d * y0 - f * y1) / g;
  c[2] = y2 / g;
  c[1] = (y1 - f * c[2]) / e;
  c[0] = (y0 - b * c[1] - d * c[2]) / a;
  return true;
}

bool fit_local_quadratic(std::span<const StripePoint> line, int i, int half, bool include_self,
                         LocalQuadratic* fit) {
  const int n = static_cast<int>(line.size());
  const int lo = std::max(0, i - half);
  const int hi = std::min(n - 1, i + half);
  double ux = line[hi].x - line[lo].x;
  double uy = line[hi].y - line[lo].y;
  const double norm = std::sqrt(ux * ux + uy * uy);
  if (norm < 1e-9) return false;
  ux /= norm;
  uy /= norm;
  double m[3][3] = {};
  double r[3] = {};
  int count = 0;
  for (int j = lo; j <= hi; ++j) {
    if (j == i && !include_self) continue;
    const double dx = line[j].x - line[i].x;
    const double dy = line[j].y - line[i].y;
    const double s = dx * ux + dy * uy;
    const double a = -dx * uy + dy * ux;
    const double f[3] = {1.0, s, s * s};
    for (int p = 0; p < 3; ++p) {
      r[p] += f[p] * a;
      for (int q = 0; q < 3; ++q) m[p][q] += f[p] * f[q];
    }
    ++count;
  }
  if (count < 4) return false;
  double c[3];
  if (!solve_spd3(m, r, c)) return false;
  fit->ux = ux;
  fit->uy = uy;
  fit->c0 = c[0];
  fit->c1 = c[1];
  fit->c2 = c[2];
  return true;
}

void check_candidates(const StripeOptions& options, int candidates, double searched_fraction) {
  if (candidates <= options.max_candidates) return;
  std::ostringstream os;
  os << "stripe: " << candidates << " line candidates";
  if (searched_fraction < 1.0) {
    os << " in the first " << std::max(1, static_cast<int>(std::lround(100.0 * searched_fraction)))
       << "% of the lit area";
  }
  os << ", more than max_candidates " << options.max_candidates
     << ": the frame is lit all over or is noise; check the laser-off frame, the exposure and "
        "bit_depth, or raise max_candidates";
  throw MeasureError(os.str());
}

void check_linked_polylines(const StripeOptions& options, int polylines, bool stopped_early) {
  if (polylines <= options.max_linked_polylines) return;
  std::ostringstream os;
  if (stopped_early) {
    os << "stripe: more than max_linked_polylines " << options.max_linked_polylines
       << " linked polylines (linking stopped there)";
  } else {
    os << "stripe: " << polylines << " linked polylines, more than max_linked_polylines "
       << options.max_linked_polylines;
  }
  os << ": the frame is noise or full of short streaks rather than one stripe; check the "
        "laser-off frame, the exposure and bit_depth, or raise max_linked_polylines";
  throw MeasureError(os.str());
}

void PolylineCleaner::clean(const StripeOptions& options, Polylines* lines, StripeStats* stats) {
  if (lines->size() > options.max_linked_polylines) {
    const int linked = lines->size();
    lines->clear();  // no partial result beside the error
    check_linked_polylines(options, linked, false);
  }
  join(options, lines, stats);
  reject_rough(options, lines, stats);
  keep_longest(options, lines, stats);
  trim_ends(options, lines, stats);
  stats->points = lines->total_points();
}

void PolylineCleaner::trim_ends(const StripeOptions& options, Polylines* lines,
                                StripeStats* stats) {
  if (options.trim_ends_px <= 0.0) return;
  scratch_.clear();
  for (int l = 0; l < lines->size(); ++l) {
    const auto line = (*lines)[l];
    const int n = static_cast<int>(line.size());
    int first = 0;
    double length = 0.0;
    while (first + 1 < n) {
      length += std::hypot(line[first + 1].x - line[first].x, line[first + 1].y - line[first].y);
      if (length > options.trim_ends_px) break;
      ++first;
    }
    int last = n - 1;
    length = 0.0;
    while (last > first) {
      length += std::hypot(line[last].x - line[last - 1].x, line[last].y - line[last - 1].y);
      if (length > options.trim_ends_px) break;
      --last;
    }
    // A polyline shorter than both trims together is dropped with them.
    if (last - first < 1) {
      stats->trimmed += n;
      continue;
    }
    stats->trimmed += n - (last - first + 1);
    scratch_.begin_polyline();
    for (int i = first; i <= last; ++i) scratch_.push_back(line[i]);
  }
  lines->assign(scratch_);
}

void PolylineCleaner::join(const StripeOptions& options, Polylines* lines, StripeStats* stats) {
  const int n = lines->size();
  if (n < 2 || options.max_gap_px <= 0.0) return;
  const double cos_max = std::cos(options.max_join_angle_deg * std::numbers::pi / 180.0);
  // Ends that can be joined are at most max_gap_px apart, so they lie in the same or neighbouring
  // cells of a grid of that pitch; the ends sorted by cell give each end's neighbours by binary
  // search.
  const double cell_px = std::max(options.max_gap_px, 1.0);
  constexpr std::int64_t kCellsPerRow = std::int64_t{1} << 31;
  auto cell_of = [&](double x, double y) {
    const auto cx = static_cast<std::int64_t>(std::floor(x / cell_px)) + (kCellsPerRow >> 1);
    const auto cy = static_cast<std::int64_t>(std::floor(y / cell_px)) + (kCellsPerRow >> 1);
    return cy * kCellsPerRow + cx;
  };
  ends_.clear();
  for (int a = 0; a < 2 * n; ++a) {
    const auto la = (*lines)[a / 2];
    if (la.size() < 3) continue;
    const EndGeometry e = end_geometry(la, a % 2 == 1);
    ends_.push_back({e.x, e.y, e.tx, e.ty, cell_of(e.x, e.y), a});
  }
  by_cell_.assign(ends_.begin(), ends_.end());
  std::sort(by_cell_.begin(), by_cell_.end(), [](const End& l, const End& r) {
    return l.cell != r.cell ? l.cell < r.cell : l.id < r.id;
  });
  candidates_.clear();
  for (const End& ea : ends_) {
    for (std::int64_t dy = -1; dy <= 1; ++dy) {
      for (std::int64_t dx = -1; dx <= 1; ++dx) {
        const std::int64_t cell = ea.cell + dy * kCellsPerRow + dx;
        auto it = std::lower_bound(by_cell_.begin(), by_cell_.end(), cell,
                                   [](const End& e, std::int64_t c) { return e.cell < c; });
        for (; it != by_cell_.end() && it->cell == cell; ++it) {
          const End& eb = *it;
          // Each pair once, as (lower end, higher end), and never two ends of one polyline.
          if (eb.id <= ea.id || eb.id / 2 == ea.id / 2) continue;
          const double gx = eb.x - ea.x;
          const double gy = eb.y - ea.y;
          const double gap = std::hypot(gx, gy);
          if (gap > options.max_gap_px) continue;
          // Both ends point at each other and the tangents agree: one curve broken by a gap.
          if (-(ea.tx * eb.tx + ea.ty * eb.ty) < cos_max) continue;
          if (gap > 1e-9 && ((ea.tx * gx + ea.ty * gy) / gap < cos_max ||
                             -(eb.tx * gx + eb.ty * gy) / gap < cos_max)) {
            continue;
          }
          if (static_cast<int>(candidates_.size()) >= options.max_join_candidates) {
            std::ostringstream os;
            os << "stripe: more than max_join_candidates " << options.max_join_candidates
               << " pairs of polyline ends within max_gap_px " << options.max_gap_px
               << " px of each other (" << n
               << " polylines): the frame is noise or full of short streaks; check the laser-off "
                  "frame and the exposure, or lower max_gap_px";
            throw MeasureError(os.str());
          }
          candidates_.push_back({gap, ea.id, eb.id});
        }
      }
    }
  }
  if (candidates_.empty()) return;
  std::sort(candidates_.begin(), candidates_.end(),
            [](const JoinCandidate& l, const JoinCandidate& r) {
              if (l.gap != r.gap) return l.gap < r.gap;
              return l.end_a != r.end_a ? l.end_a < r.end_a : l.end_b < r.end_b;
            });
  partner_.assign(2 * n, -1);
  group_.resize(n);
  std::iota(group_.begin(), group_.end(), 0);
  int joined = 0;
  for (const auto& c : candidates_) {
    if (partner_[c.end_a] >= 0 || partner_[c.end_b] >= 0) continue;
    const int ra = find_root(group_, c.end_a / 2);
    const int rb = find_root(group_, c.end_b / 2);
    if (ra == rb) continue;  // would close a loop
    group_[ra] = rb;
    partner_[c.end_a] = c.end_b;
    partner_[c.end_b] = c.end_a;
    ++joined;
  }
  if (joined == 0) return;
  stats->joined += joined;

  // Walk each chain from a polyline with a free end.
  scratch_.clear();
  emitted_.assign(n, 0);
  for (int start = 0; start < n; ++start) {
    if (emitted_[start]) continue;
    int entry;  // the end through which the chain enters the polyline
    if (partner_[2 * start] < 0) {
      entry = 2 * start;
    } else if (partner_[2 * start + 1] < 0) {
      entry = 2 * start + 1;
    } else {
      continue;  // inside a chain; reached from its free end
    }
    scratch_.begin_polyline();
    int cur = start;
    while (true) {
      emitted_[cur] = 1;
      const auto line = (*lines)[cur];
      const bool forward = entry % 2 == 0;
      if (forward) {
        for (const auto& p : line) scratch_.push_back(p);
      } else {
        for (auto it = line.rbegin(); it != line.rend(); ++it) scratch_.push_back(*it);
      }
      const int exit = forward ? 2 * cur + 1 : 2 * cur;
      const int next = partner_[exit];
      if (next < 0) break;
      cur = next / 2;
      entry = next;
    }
  }
  lines->assign(scratch_);
}

void PolylineCleaner::reject_rough(const StripeOptions& options, Polylines* lines,
                                   StripeStats* stats) {
  const int k = options.smooth_half_window;
  for (int iteration = 0; iteration < 4; ++iteration) {
    const auto all = lines->all_points();
    residual_.assign(all.size(), 0.0);
    keep_.assign(all.size(), 1);
    int offset = 0;
    for (int l = 0; l < lines->size(); ++l) {
      const auto line = (*lines)[l];
      const int n = static_cast<int>(line.size());
      for (int i = 0; i < n && n >= 5; ++i) {
        // The point's offset from a quadratic fitted to its neighbours (the point itself left
        // out) is its residual.
        LocalQuadratic q;
        if (fit_local_quadratic(line, i, k, false, &q)) residual_[offset + i] = std::abs(q.c0);
      }
      offset += n;
    }
    // Remove only the worst point of each neighbourhood, so that one outlier does not take its
    // neighbours (whose fits it spoils) with it; iterate.
    int removed = 0;
    offset = 0;
    for (int l = 0; l < lines->size(); ++l) {
      const int n = static_cast<int>((*lines)[l].size());
      for (int i = 0; i < n; ++i) {
        const double ri = residual_[offset + i];
        if (ri <= options.max_smooth_residual_px) continue;
        bool worst = true;
        for (int j = std::max(0, i - k); j <= std::min(n - 1, i + k) && worst; ++j) {
          const double rj = residual_[offset + j];
          if (rj > ri || (rj == ri && j < i)) worst = false;
        }
        if (worst) {
          keep_[offset + i] = 0;
          ++removed;
        }
      }
      offset += n;
    }
    if (removed == 0) return;
    stats->rejected_smooth += removed;
    scratch_.clear();
    offset = 0;
    for (int l = 0; l < lines->size(); ++l) {
      const auto line = (*lines)[l];
      scratch_.begin_polyline();
      for (size_t i = 0; i < line.size(); ++i) {
        if (keep_[offset + i]) scratch_.push_back(line[i]);
      }
      scratch_.end_polyline(1);
      offset += static_cast<int>(line.size());
    }
    lines->assign(scratch_);
  }
}

void PolylineCleaner::keep_longest(const StripeOptions& options, Polylines* lines,
                                   StripeStats* stats) {
  lengths_.clear();
  for (int l = 0; l < lines->size(); ++l) lengths_.emplace_back(lines->length_px(l), l);
  std::sort(lengths_.begin(), lengths_.end(),
            [](const auto& a, const auto& b) { return a.first > b.first; });
  scratch_.clear();
  int kept = 0;
  for (const auto& [length, l] : lengths_) {
    const auto line = (*lines)[l];
    if (length < options.min_length_px || kept >= options.max_polylines) {
      ++stats->dropped_polylines;
      stats->dropped_points += static_cast<int>(line.size());
      continue;
    }
    scratch_.begin_polyline();
    for (const auto& p : line) scratch_.push_back(p);
    ++kept;
  }
  lines->assign(scratch_);
}

}  // namespace station::measure
