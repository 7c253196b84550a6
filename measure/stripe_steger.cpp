// Steger's line detector: tiled Gaussian derivatives, Taylor-expansion centres, linking.
#include "measure/stripe_steger.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <new>
#include <numbers>
#include <type_traits>
#include <utility>

#include <sys/mman.h>

#include <opencv2/imgproc.hpp>

#include "measure/vector_clones.h"

namespace station::measure {

namespace {

constexpr int kTile = TileMask::kTile;
constexpr int kTableSteps = 1024;
enum Derivative { kR = 0, kRx, kRy, kRxx, kRxy, kRyy };

// Steger's discrete scale space uses the Gaussian integrated over each pixel and its
// derivatives, so that the kernels stay exact for small sigma: the convolution kernel of `order`
// 0, 1, 2 at offset u (px, any real) is the Gaussian's integral over [u - 1/2, u + 1/2] and its
// first and second derivatives in u.
double integrated_gaussian(double sigma, double u, int order) {
  auto phi = [sigma](double x) {
    return std::exp(-0.5 * x * x / (sigma * sigma)) / (std::sqrt(2.0 * std::numbers::pi) * sigma);
  };
  auto Phi = [sigma](double x) { return 0.5 * std::erfc(-x / (sigma * std::numbers::sqrt2)); };
  auto dphi = [&](double x) { return -x / (sigma * sigma) * phi(x); };
  if (order == 0) return Phi(u + 0.5) - Phi(u - 0.5);
  if (order == 1) return phi(u + 0.5) - phi(u - 0.5);
  return dphi(u + 0.5) - dphi(u - 0.5);
}

// The kernels at the pixel offsets -radius .. radius, as correlation kernels (what
// cv::sepFilter2D applies): k_corr(m) = k_conv(-m).
cv::Mat integrated_gaussian_kernel(double sigma, int radius, int order) {
  cv::Mat k(2 * radius + 1, 1, CV_32F);
  double sum = 0.0;
  for (int m = -radius; m <= radius; ++m) {
    const double v = integrated_gaussian(sigma, -m, order);
    k.at<float>(m + radius) = static_cast<float>(v);
    sum += v;
  }
  if (order == 0) k /= sum;  // truncation: keep a flat image flat
  return k;
}

// Lanczos-3 weights for a sample at fractional offset t in [0, 1): taps at -2..3. The six
// sin(pi x) are +-sin(pi t) and the six sin(pi x / 3) follow from one sincos by angle addition.
void lanczos_weights(double t, double w[6]) {
  // cos and sin of pi k / 3 for the taps k = -2..3.
  static constexpr double kCos[6] = {-0.5, 0.5, 1.0, 0.5, -0.5, -1.0};
  static constexpr double kSin[6] = {-0.8660254037844386, -0.8660254037844386, 0.0,
                                     0.8660254037844386,  0.8660254037844386,  0.0};
  const double sin_t = std::sin(std::numbers::pi * t);
  const double sin_t3 = std::sin(std::numbers::pi * t / 3.0);
  const double cos_t3 = std::cos(std::numbers::pi * t / 3.0);
  double sum = 0.0;
  for (int i = 0; i < 6; ++i) {
    const int k = i - 2;
    const double x = t - k;
    double v = 1.0;
    if (std::abs(x) > 1e-9) {
      // sin(pi (t - k)) = (-1)^k sin(pi t); sin(pi (t - k) / 3) by angle addition.
      const double s1 = (k % 2 == 0 ? 1.0 : -1.0) * sin_t;
      const double s3 = sin_t3 * kCos[i] - cos_t3 * kSin[i];
      v = 3.0 * s1 * s3 / (std::numbers::pi * std::numbers::pi * x * x);
    }
    w[i] = v;
    sum += v;
  }
  for (int i = 0; i < 6; ++i) w[i] /= sum;
}

// The Lanczos table (StegerExtractor::lanczos_table_): for kTableSteps + 1 offsets t = i /
// kTableSteps, the 6 weights of lanczos_weights and two zeros, so that an entry is one register.
constexpr int kTableStride = 8;

// The 6 x 6 Lanczos taps at offsets (tx, ty) in [0, 1) from (x0, y0) of images first .. first +
// count - 1, all inside them. The weights by linear interpolation in the table (error ~1e-7),
// a register each; each row of taps is one 8-lane register (the last two lanes weighted 0) and the
// weights are shared by the images. Float sums of 36 terms: the centre moves by about 1e-6 px, far
// below the stripe's noise (0.035 px RMS, docs/measurement.md).
STATION_VECTOR_CLONES
void sample_inside(const cv::Mat* images, const float* table, int x0, int y0, double tx, double ty,
                   int first, int count, double* out) {
  auto weights = [table](double t) {
    const double u = t * kTableSteps;
    const int i = std::min(static_cast<int>(u), kTableSteps - 1);
    const float f = static_cast<float>(u - i);
    const Vec8 a = load8(table + kTableStride * i);
    const Vec8 b = load8(table + kTableStride * (i + 1));
    return a + f * (b - a);
  };
  const Vec8 wx = weights(tx);
  const Vec8 wy = weights(ty);
  Vec8 w[6];
  for (int j = 0; j < 6; ++j) w[j] = wx * wy[j];
  for (int k = first; k < first + count; ++k) {
    Vec8 acc = Vec8{};
    for (int j = 0; j < 6; ++j) acc += load8(images[k].ptr<float>(y0 - 2 + j) + (x0 - 2)) * w[j];
    out[k] = horizontal_sum(acc);
  }
}

struct Sampler {
  const cv::Mat* images;
  int width, height;
  const float* table;  // kTableStride per offset (kTableSteps + 1 offsets)

  // Lanczos weights at t in [0, 1) by linear interpolation in the table (error ~1e-7).
  void weights(double t, double w[6]) const {
    const double u = t * kTableSteps;
    const int i = std::min(static_cast<int>(u), kTableSteps - 1);
    const double f = u - i;
    const float* a = table + kTableStride * i;
    const float* b = a + kTableStride;
    for (int k = 0; k < 6; ++k) w[k] = a[k] + f * (static_cast<double>(b[k]) - a[k]);
  }

  // Images first .. first + count - 1 into out[first ..].
  void sample(double x, double y, double out[6], int first = 0, int count = 6) const {
    const int x0 = static_cast<int>(std::floor(x));
    const int y0 = static_cast<int>(std::floor(y));
    if (x0 >= 2 && y0 >= 2 && x0 + 5 < width && y0 + 3 < height) {
      // Inside the buffer (every candidate but those at the ROI's border).
      sample_inside(images, table, x0, y0, x - x0, y - y0, first, count, out);
      return;
    }
    double wx[6], wy[6];
    weights(x - x0, wx);
    weights(y - y0, wy);
    int xs[6], ys[6];
    for (int i = 0; i < 6; ++i) {
      xs[i] = std::clamp(x0 - 2 + i, 0, width - 1);
      ys[i] = std::clamp(y0 - 2 + i, 0, height - 1);
    }
    for (int k = first; k < first + count; ++k) {
      double acc = 0.0;
      for (int j = 0; j < 6; ++j) {
        const float* row = images[k].ptr<float>(ys[j]);
        double line = 0.0;
        for (int i = 0; i < 6; ++i) line += wx[i] * row[xs[i]];
        acc += wy[j] * line;
      }
      out[k] = acc;
    }
  }
};

// Principal direction of the Hessian for a bright line: the eigenvector of its most negative
// eigenvalue, which must also be the one of largest magnitude (Steger 1998).
bool line_normal(double rxx, double rxy, double ryy, double* lambda, double* nx, double* ny) {
  const double half_trace = 0.5 * (rxx + ryy);
  const double disc = std::sqrt(0.25 * (rxx - ryy) * (rxx - ryy) + rxy * rxy);
  const double l1 = half_trace - disc;  // most negative
  const double l2 = half_trace + disc;
  if (!(l1 < 0.0) || std::abs(l1) < std::abs(l2)) return false;
  // (rxy, l1 - rxx) and (l1 - ryy, rxy) both span the eigenvector; take the larger.
  double ax = rxy, ay = l1 - rxx;
  double bx = l1 - ryy, by = rxy;
  double vx, vy;
  if (ax * ax + ay * ay >= bx * bx + by * by) {
    vx = ax;
    vy = ay;
  } else {
    vx = bx;
    vy = by;
  }
  const double norm = std::sqrt(vx * vx + vy * vy);
  if (norm < 1e-30) {
    // Isotropic curvature in x and y with no cross term: rxx == ryy < 0 is a blob, not a line.
    return false;
  }
  *lambda = l1;
  *nx = vx / norm;
  *ny = vy / norm;
  return true;
}

}  // namespace

StegerExtractor::StegerExtractor(const StripeOptions& options) : options_(options) {
  validate(options_);
  sigma_stripe_ = options_.width_px / 4.0;
  sigma_ = steger_sigma_px(options_);
  radius_ = static_cast<int>(std::ceil(3.5 * sigma_));
  cv::Mat kernels[3];
  for (int order = 0; order < 3; ++order) {
    kernels[order] = integrated_gaussian_kernel(sigma_, radius_, order);
  }
  filter_.set_kernels(kernels);
  // exact_derivatives' taps: the pixels q = floor(x) - r .. floor(x) + r + 1, at offsets
  // u = x - q = t + r - j for the sub-pixel part t of x, r = ceil(3 sigma) (8 taps, one register,
  // at sigma 1; beyond 3 sigma the kernels weigh the stripe's tails, under 1e-5 px of the
  // centre); the order-0 row normalised as the filter's kernel is.
  exact_radius_ = static_cast<int>(std::ceil(3.0 * sigma_));
  kernel_taps_ = 2 * exact_radius_ + 2;
  kernel_stride_ = (kernel_taps_ + kLanes - 1) / kLanes * kLanes;  // zeros past the taps
  kernel_table_.assign(static_cast<size_t>(3 * kernel_stride_) * (kTableSteps + 1), 0.0f);
  // The kernels at x and at y, and a row of pixels for kernels too wide for the registers.
  kernel_scratch_.assign(static_cast<size_t>(7 * kernel_stride_), 0.0f);
  for (int i = 0; i <= kTableSteps; ++i) {
    const double t = static_cast<double>(i) / kTableSteps;
    float* entry = kernel_table_.data() + static_cast<size_t>(3 * kernel_stride_) * i;
    for (int order = 0; order < 3; ++order) {
      double sum = 0.0;
      for (int j = 0; j < kernel_taps_; ++j) {
        const double v = integrated_gaussian(sigma_, t + exact_radius_ - j, order);
        entry[order * kernel_stride_ + j] = static_cast<float>(v);
        sum += v;
      }
      if (order == 0) {
        for (int j = 0; j < kernel_taps_; ++j) entry[j] = static_cast<float>(entry[j] / sum);
      }
    }
  }
  lanczos_table_.assign(kTableStride * (kTableSteps + 1), 0.0f);
  for (int i = 0; i <= kTableSteps; ++i) {
    double w[6];
    lanczos_weights(static_cast<double>(i) / kTableSteps, w);
    std::copy(w, w + 6, lanczos_table_.begin() + kTableStride * i);
  }
  // A Gaussian profile of peak C and sigma s, smoothed by sigma, has -C s / (s^2 + sigma^2)^1.5
  // as its second derivative at the centre: the contrast thresholds in that unit.
  const double st2 = sigma_stripe_ * sigma_stripe_ + sigma_ * sigma_;
  expected_st2_ = st2;
  // refine() reads up to 0.6 px (Newton) + 3 px (Lanczos taps) from a candidate's pixel, and the
  // floor at the side distance (+ rounding).
  margin_px_ = static_cast<int>(std::ceil(std::max(4.0, side_px() + 1.5)));
  contrast_to_curvature_ = sigma_stripe_ / (st2 * std::sqrt(st2));
}

void StegerExtractor::extract(const cv::Mat& image, const cv::Mat& background, Polylines* out) {
  validate_images(image, background);
  const cv::Rect roi = effective_roi(options_, image.size());
  out->clear();
  stats_ = StripeStats{};
  const FrameDepth depth = frame_depth(options_, image(roi));
  stats_.bit_depth = depth.bits;
  dn_scale_ = depth.dn_scale;
  low_threshold_ = options_.min_contrast_dn * dn_scale_ * contrast_to_curvature_;
  high_threshold_ = options_.start_contrast_dn * dn_scale_ * contrast_to_curvature_;
  const cv::Mat off = background.empty() ? cv::Mat() : background(roi);
  // The frames for exact_derivatives, during this call only (also when it throws).
  on_ = image(roi);
  off_ = off;
  struct Release {
    StegerExtractor* extractor;
    ~Release() {
      extractor->on_ = cv::Mat();
      extractor->off_ = cv::Mat();
    }
  } release{this};
  ensure_buffers(roi.size());
  compute_tiles(image(roi), off);

  candidates_.clear();
  const int lit_tiles = static_cast<int>(std::count(active_.begin(), active_.end(), 1));
  int searched = 0;
  for (int ty = 0; ty < tiles_y_; ++ty) {
    for (int tx = 0; tx < tiles_x_; ++tx) {
      if (!active_[ty * tiles_x_ + tx]) continue;
      find_candidates(cv::Rect(tx * kTile, ty * kTile, kTile, kTile) &
                      cv::Rect(0, 0, buffer_size_.width, buffer_size_.height));
      ++searched;
      // Stop at the cap: a frame of noise would otherwise cost the refinement of every pixel.
      stats_.candidates = static_cast<int>(candidates_.size());
      check_candidates(options_, stats_.candidates, static_cast<double>(searched) / lit_tiles);
    }
  }
  stats_.candidates = static_cast<int>(candidates_.size());
  for (int i = 0; i < stats_.candidates; ++i) {
    index_.at<int>(candidates_[i].py, candidates_[i].px) = i;
  }
  const bool linked_all = link(out, roi.tl());
  for (const auto& c : candidates_) index_.at<int>(c.py, c.px) = -1;
  if (!linked_all) {
    out->clear();
    check_linked_polylines(options_, stats_.linked_polylines, true);
  }
  cleaner_.clean(options_, out, &stats_);
  curvature_.correct(ridge_blur_variance_px2(options_), options_.smooth_half_window, out);
}

void StegerExtractor::ensure_buffers(cv::Size roi_size) {
  if (buffer_size_ == roi_size) return;
  buffer_size_ = roi_size;
  // The six derivative images and the index (36 MB for a 1280 x 1024 ROI) are touched only in the
  // lit tiles, a few hundred rows of a few hundred bytes, each row on its own 4 KiB page: more
  // pages than the TLB holds. On 2 MiB pages (transparent huge pages, asked for with madvise; a
  // kernel that gives none leaves 4 KiB pages, which work the same) the refinement and the
  // filter's stores miss it rarely (docs/measurement.md, "Speed").
  constexpr size_t kHugePage = size_t{2} << 20;
  const size_t plane = static_cast<size_t>(roi_size.area()) * sizeof(float);
  const size_t plane_rounded = (plane + 63) / 64 * 64;
  const size_t bytes = (7 * plane_rounded + kHugePage - 1) / kHugePage * kHugePage;
  void* memory = nullptr;
  if (posix_memalign(&memory, kHugePage, bytes) != 0) throw std::bad_alloc();
#ifdef MADV_HUGEPAGE
  madvise(memory, bytes, MADV_HUGEPAGE);  // advice only: failure leaves the 4 KiB pages
#endif
  buffer_memory_.reset(memory);
  char* base = static_cast<char*>(memory);
  for (int k = 0; k < 6; ++k) deriv_[k] = cv::Mat(buffer_size_, CV_32F, base + k * plane_rounded);
  index_ = cv::Mat(buffer_size_, CV_32S, base + 6 * plane_rounded);
  index_.setTo(-1);
}

void StegerExtractor::prepare(cv::Size image_size, int type) {
  const cv::Rect roi = effective_roi(options_, image_size);
  ensure_buffers(roi.size());
  for (auto& d : deriv_) d.setTo(0.0f);  // first touch of the pages
  (void)type;                            // the filter's buffers do not depend on the pixel type
  filter_.reserve(roi.width);
  candidates_.reserve(16384);
  order_.reserve(16384);
  used_.reserve(16384);
  forward_.reserve(8192);
  backward_.reserve(8192);
}

void StegerExtractor::compute_tiles(const cv::Mat& on, const cv::Mat& off) {
  const int w = on.cols;
  const int h = on.rows;
  tiles_x_ = (w + kTile - 1) / kTile;
  tiles_y_ = (h + kTile - 1) / kTile;
  tiles_.compute(on, off, options_.min_contrast_dn * dn_scale_);
  active_.resize(tiles_x_ * tiles_y_);
  for (int ty = 0; ty < tiles_y_; ++ty) {
    for (int tx = 0; tx < tiles_x_; ++tx) active_[ty * tiles_x_ + tx] = tiles_.active(tx, ty);
  }
  // Filter runs of active tiles at once, a run continuing down through the bands while the next
  // band has a run over the same tiles (a steep stripe). The derivatives are needed margin_px_
  // beyond the tiles (interpolation taps, the Newton steps, the floor samples); the filter reads
  // the kernel's radius beyond that and replicates the ROI's border, so pixels outside the ROI
  // are never read.
  runs_.clear();
  for (int ty = 0; ty < tiles_y_; ++ty) {
    int tx = 0;
    while (tx < tiles_x_) {
      if (!active_[ty * tiles_x_ + tx]) {
        ++tx;
        continue;
      }
      const int start = tx;
      while (tx < tiles_x_ && active_[ty * tiles_x_ + tx]) ++tx;
      bool merged = false;
      for (auto& r : runs_) {
        if (r.x0 == start && r.x1 == tx && r.y1 == ty) {
          r.y1 = ty + 1;
          merged = true;
          break;
        }
      }
      if (!merged) runs_.push_back({start, tx, ty, ty + 1});
    }
  }
  const cv::Rect all(0, 0, w, h);
  for (const auto& r : runs_) {
    const cv::Rect run =
        cv::Rect(r.x0 * kTile - margin_px_, r.y0 * kTile - margin_px_,
                 (r.x1 - r.x0) * kTile + 2 * margin_px_, (r.y1 - r.y0) * kTile + 2 * margin_px_) &
        all;
    filter_.compute(on, off, run, deriv_);
  }
}

void StegerExtractor::find_candidates(const cv::Rect& tile) {
  for (int y = tile.y; y < tile.y + tile.height; ++y) {
    const float* rxx = deriv_[kRxx].ptr<float>(y);
    const float* rxy = deriv_[kRxy].ptr<float>(y);
    const float* ryy = deriv_[kRyy].ptr<float>(y);
    for (int x = tile.x; x < tile.x + tile.width; ++x) {
      // Cheap rejection first: the most negative eigenvalue is at least min(rxx, ryy) - |rxy|
      // (Gershgorin), so below the threshold there it cannot reach it.
      if (-(std::min(rxx[x], ryy[x]) - std::abs(rxy[x])) < low_threshold_) continue;
      Candidate c;
      if (refine(x, y, &c)) candidates_.push_back(c);
    }
  }
}

bool StegerExtractor::refine(int px, int py, Candidate* c) const {
  const Sampler sampler{deriv_.data(), buffer_size_.width, buffer_size_.height,
                        lanczos_table_.data()};
  double d[6];
  for (int k = 0; k < 6; ++k) d[k] = deriv_[k].at<float>(py, px);
  double lambda, nx, ny;
  if (!line_normal(d[kRxx], d[kRxy], d[kRyy], &lambda, &nx, &ny)) return false;
  if (-lambda < low_threshold_) return false;
  // Steger's test: the Taylor expansion's extremum along the normal lies in this pixel. A margin
  // of 0.15 px lets the refined position decide cases that the single step gets wrong (it
  // overshoots by up to a tenth of a pixel near the pixel's border).
  double t = -(d[kRx] * nx + d[kRy] * ny) / lambda;
  if (std::abs(t * nx) > 0.65 || std::abs(t * ny) > 0.65) return false;
  double x = px + t * nx;
  double y = py + t * ny;
  for (int iteration = 0; iteration < 4; ++iteration) {
    sampler.sample(x, y, d, kRx, 5);  // the smoothed image itself is needed only at the end
    if (!line_normal(d[kRxx], d[kRxy], d[kRyy], &lambda, &nx, &ny)) return false;
    t = -(d[kRx] * nx + d[kRy] * ny) / lambda;
    x += t * nx;
    y += t * ny;
    // Newton converges quadratically here (error e -> ~e^2 / 2): after a step under 2e-3 px the
    // next would be ~1e-6 px.
    if (std::abs(t) < 2e-3) break;
    // Clearly another pixel's point: that pixel finds it.
    if (std::abs(x - px) > 0.6 || std::abs(y - py) > 0.6) return false;
  }
  // One point per pixel: it must fall into this pixel's square. A centre on the border between
  // two pixels may be found from both (rounding); link() keeps one of such twins.
  constexpr double kHalf = 0.5 + 1e-3;  // above the convergence error of the Newton steps
  if (!(std::abs(x - px) <= kHalf && std::abs(y - py) <= kHalf)) return false;
  // The last step was under 2e-3 px: its Hessian stands for the point's.
  if (-lambda < low_threshold_) return false;
  sampler.sample(x, y, d, kR, 1);
  // Width and peak from the Gaussian-profile model: r0 = C s / st, r'' = -r0 / st^2 with
  // st^2 = s^2 + sigma^2 + 1/6 (the pixel's and the integrated kernel's box, 1/12 each). r0 is
  // taken over the local floor, the lower smoothed level on either side of the stripe.
  const double side = side_px();
  auto smoothed_at = [this](double sx, double sy) {
    // Rounding half up, as std::lround for the coordinates that are not clamped to 0.
    const int ix = std::clamp(static_cast<int>(sx + 0.5), 0, buffer_size_.width - 1);
    const int iy = std::clamp(static_cast<int>(sy + 0.5), 0, buffer_size_.height - 1);
    return static_cast<double>(deriv_[kR].at<float>(iy, ix));
  };
  // The floor changes slowly: the nearest pixels on either side will do.
  const double floor = std::max(0.0, std::min(smoothed_at(x + side * nx, y + side * ny),
                                              smoothed_at(x - side * nx, y - side * ny)));
  const double r0 = std::max(d[kR] - floor, 1e-9);
  constexpr double kBoxes = 1.0 / 6.0;
  const double st2 = std::max(r0 / -lambda, sigma_ * sigma_ + kBoxes);
  const double s2 = std::max(st2 - sigma_ * sigma_ - kBoxes, 0.0625);
  c->x = x;
  c->y = y;
  c->nx = nx;
  c->ny = ny;
  c->strength = -lambda;
  c->amplitude = r0 * std::sqrt(st2 / s2);
  c->width = 4.0 * std::sqrt(s2);
  c->px = px;
  c->py = py;
  return true;
}

namespace {

// Up to this many 8-lane chunks of kernel taps (32 taps: sigma up to 4.3 px) in registers;
// wider kernels take the scalar loop.
constexpr int kMaxTapChunks = 4;

// Row `y` of the frames at the n pixels from x0 (clamped into the frame), subtracted as the
// filter subtracts (subtract_span), as floats into out[0 .. n); out[n ..] is left as it is.
template <typename T>
STATION_INLINE void subtracted_row(const cv::Mat& on, const cv::Mat& off, int x0, int y, int n,
                                   float* out) {
  y = std::clamp(y, 0, on.rows - 1);
  const T* a = on.ptr<T>(y);
  const T* b = off.empty() ? nullptr : off.ptr<T>(y);
  if (x0 >= 0 && x0 + n <= on.cols) {
    subtract_span(a + x0, b == nullptr ? nullptr : b + x0, n, out);
    return;
  }
  for (int i = 0; i < n; ++i) {
    const int x = std::clamp(x0 + i, 0, on.cols - 1);
    subtract_span(a + x, b == nullptr ? nullptr : b + x, 1, out + i);
  }
}

// Eight subtracted pixels from p (and q, the laser-off row, or null) as floats: integer frames
// in vector registers, float frames (whose values past the taps might not be finite) by the
// scalar path.
template <typename T>
struct Lanes8;  // eight pixels of an integer frame in one vector
template <>
struct Lanes8<std::uint8_t> {
  typedef std::uint8_t type __attribute__((vector_size(8)));
};
template <>
struct Lanes8<std::uint16_t> {
  typedef std::uint16_t type __attribute__((vector_size(16)));
};

template <typename T>
STATION_INLINE Vec8 subtracted8(const T* p, const T* q) {
  using VT = typename Lanes8<T>::type;
  VT a;
  std::memcpy(&a, p, sizeof a);
  if (q != nullptr) {
    VT b;
    std::memcpy(&b, q, sizeof b);
    a = a - (a < b ? a : b);  // saturating at zero
  }
  return __builtin_convertvector(a, Vec8);
}

// r .. ryy from the kernels kx, ky (orders 0, 1, 2, each C x 8 taps, zero past the n real
// ones) and the rows of the subtracted frame: each row weighted by the three y kernels into
// three accumulators, which the x kernels then reduce. C is a template argument so that the
// accumulators stay in registers.
template <typename T, int C>
STATION_VECTOR_CLONES void exact_sums(const cv::Mat& on, const cv::Mat& off, int x0, int y0, int n,
                                      const float* kx, const float* ky, double d[6]) {
  constexpr int stride = C * kLanes;
  Vec8 acc0[C] = {}, acc1[C] = {}, acc2[C] = {};
  alignas(32) float row[stride] = {};
  // Whole registers of pixels can be read from the row (integer frames only, see subtracted8).
  const bool vector_rows = !std::is_floating_point_v<T> && x0 >= 0 && x0 + stride <= on.cols;
  for (int j = 0; j < n; ++j) {
    Vec8 p[C];
    bool loaded = false;
    if constexpr (!std::is_floating_point_v<T>) {
      if (vector_rows) {
        const int y = std::clamp(y0 + j, 0, on.rows - 1);
        const T* a = on.ptr<T>(y) + x0;
        const T* b = off.empty() ? nullptr : off.ptr<T>(y) + x0;
        for (int c = 0; c < C; ++c) {
          p[c] = subtracted8(a + c * kLanes, b == nullptr ? nullptr : b + c * kLanes);
        }
        loaded = true;
      }
    }
    if (!loaded) {
      subtracted_row<T>(on, off, x0, y0 + j, n, row);
      for (int c = 0; c < C; ++c) p[c] = load8(row + c * kLanes);
    }
    const float w0 = ky[j], w1 = ky[stride + j], w2 = ky[2 * stride + j];
    for (int c = 0; c < C; ++c) {
      acc0[c] += w0 * p[c];
      acc1[c] += w1 * p[c];
      acc2[c] += w2 * p[c];
    }
  }
  Vec8 s[6] = {};
  for (int c = 0; c < C; ++c) {
    const Vec8 k0 = load8(kx + c * kLanes);
    const Vec8 k1 = load8(kx + stride + c * kLanes);
    const Vec8 k2 = load8(kx + 2 * stride + c * kLanes);
    s[0] += k0 * acc0[c];  // r
    s[1] += k1 * acc0[c];  // rx
    s[2] += k0 * acc1[c];  // ry
    s[3] += k2 * acc0[c];  // rxx
    s[4] += k1 * acc1[c];  // rxy
    s[5] += k0 * acc2[c];  // ryy
  }
  for (int k = 0; k < 6; ++k) d[k] = horizontal_sum(s[k]);
}

template <typename T>
void exact_sums_of(int chunks, const cv::Mat& on, const cv::Mat& off, int x0, int y0, int n,
                   const float* kx, const float* ky, double d[6]) {
  switch (chunks) {
    case 1:
      exact_sums<T, 1>(on, off, x0, y0, n, kx, ky, d);
      break;
    case 2:
      exact_sums<T, 2>(on, off, x0, y0, n, kx, ky, d);
      break;
    case 3:
      exact_sums<T, 3>(on, off, x0, y0, n, kx, ky, d);
      break;
    default:
      exact_sums<T, 4>(on, off, x0, y0, n, kx, ky, d);
      break;
  }
}

// The same for kernels too wide for the registers, in double.
// `row` holds n floats.
template <typename T>
void exact_sums_wide(const cv::Mat& on, const cv::Mat& off, int x0, int y0, int n, const float* kx,
                     const float* ky, int stride, float* row, double d[6]) {
  for (int k = 0; k < 6; ++k) d[k] = 0.0;
  for (int j = 0; j < n; ++j) {
    subtracted_row<T>(on, off, x0, y0 + j, n, row);
    double r0 = 0.0, r1 = 0.0, r2 = 0.0;
    for (int i = 0; i < n; ++i) {
      r0 += kx[i] * row[i];
      r1 += kx[stride + i] * row[i];
      r2 += kx[2 * stride + i] * row[i];
    }
    d[kR] += ky[j] * r0;
    d[kRx] += ky[j] * r1;
    d[kRy] += ky[stride + j] * r0;
    d[kRxx] += ky[j] * r2;
    d[kRxy] += ky[stride + j] * r1;
    d[kRyy] += ky[2 * stride + j] * r0;
  }
}

}  // namespace

void StegerExtractor::exact_derivatives(double x, double y, double d[6]) const {
  const int n = kernel_taps_;
  const int stride = kernel_stride_;
  const int fx = static_cast<int>(std::floor(x));
  const int fy = static_cast<int>(std::floor(y));
  // The kernels at the sub-pixel offsets, by linear interpolation in the table (error ~1e-7).
  float* kx = kernel_scratch_.data();
  float* ky = kx + 3 * stride;
  auto kernels = [this, stride](double t, float* out) {
    const double u = t * kTableSteps;
    const int i = std::min(static_cast<int>(u), kTableSteps - 1);
    const float f = static_cast<float>(u - i);
    const float* a = kernel_table_.data() + static_cast<size_t>(3 * stride) * i;
    const float* b = a + 3 * stride;
    for (int k = 0; k < 3 * stride; ++k) out[k] = a[k] + f * (b[k] - a[k]);
  };
  kernels(x - fx, kx);
  kernels(y - fy, ky);
  const int x0 = fx - exact_radius_, y0 = fy - exact_radius_;
  const int chunks = stride / kLanes;
  const int depth = on_.depth();
  if (chunks <= kMaxTapChunks) {
    if (depth == CV_8U) exact_sums_of<std::uint8_t>(chunks, on_, off_, x0, y0, n, kx, ky, d);
    if (depth == CV_16U) exact_sums_of<std::uint16_t>(chunks, on_, off_, x0, y0, n, kx, ky, d);
    if (depth == CV_32F) exact_sums_of<float>(chunks, on_, off_, x0, y0, n, kx, ky, d);
  } else {
    float* row = ky + 3 * stride;  // kernel_scratch_'s last stride floats
    if (depth == CV_8U) exact_sums_wide<std::uint8_t>(on_, off_, x0, y0, n, kx, ky, stride, row, d);
    if (depth == CV_16U) {
      exact_sums_wide<std::uint16_t>(on_, off_, x0, y0, n, kx, ky, stride, row, d);
    }
    if (depth == CV_32F) exact_sums_wide<float>(on_, off_, x0, y0, n, kx, ky, stride, row, d);
  }
}

void StegerExtractor::exact_step(double* x, double* y) const {
  double d[6];
  exact_derivatives(*x, *y, d);
  double lambda, nx, ny;
  if (!line_normal(d[kRxx], d[kRxy], d[kRyy], &lambda, &nx, &ny)) return;
  const double t = -(d[kRx] * nx + d[kRy] * ny) / lambda;
  // The interpolation errs by under 0.01 px; a larger step is not that error (a line's end, a
  // crossing): the interpolated centre stands.
  if (!(std::abs(t) <= 0.1)) return;
  *x += t * nx;
  *y += t * ny;
}

namespace {

// The index into follow()'s kOffsets of the direction (dx, dy) (not both 0) rounded to the
// nearest multiple of 45 degrees, as round(atan2(dy, dx) / 45 degrees) mod 8 without the arc
// tangent: the sector boundaries lie at 22.5 degrees from the axes, |dy| = tan(22.5) |dx|.
int nearest_octant(double dx, double dy) {
  constexpr double kTan22_5 = 0.41421356237309503;  // sqrt(2) - 1
  const double ax = std::abs(dx), ay = std::abs(dy);
  if (ay < kTan22_5 * ax) return dx > 0.0 ? 0 : 4;
  if (ax < kTan22_5 * ay) return dy > 0.0 ? 2 : 6;
  if (dx > 0.0) return dy > 0.0 ? 1 : 7;
  return dy > 0.0 ? 3 : 5;
}

}  // namespace

// Follows the line from candidate `start` in direction (dx, dy), appending the indices it links
// to forward_. Steger 1998: of the three pixels in the direction of the line, take the unused line
// point that minimises the distance plus the change of direction.
int StegerExtractor::follow(int start, double dx, double dy) {
  static constexpr int kOffsets[8][2] = {{1, 0},  {1, 1},   {0, 1},  {-1, 1},
                                         {-1, 0}, {-1, -1}, {0, -1}, {1, -1}};
  constexpr double kMaxTurn = std::numbers::pi / 3.0;
  int cur = start;
  int count = 0;
  while (true) {
    const Candidate& cc = candidates_[cur];
    const int octant = nearest_octant(dx, dy);
    int best = -1;
    double best_cost = 0.0;
    double best_dx = 0.0, best_dy = 0.0;
    for (int k = -1; k <= 1; ++k) {
      const int o = (octant + k + 8) % 8;
      const int x = cc.px + kOffsets[o][0];
      const int y = cc.py + kOffsets[o][1];
      if (x < 0 || y < 0 || x >= buffer_size_.width || y >= buffer_size_.height) continue;
      const int j = index_.at<int>(y, x);
      if (j < 0 || used_[j]) continue;
      const Candidate& cj = candidates_[j];
      double jx = -cj.ny;
      double jy = cj.nx;
      if (jx * dx + jy * dy < 0.0) {
        jx = -jx;
        jy = -jy;
      }
      // cos(kMaxTurn) = 0.5: well below it the turn is too sharp, and its arc cosine not needed.
      const double cos_turn = jx * dx + jy * dy;
      if (cos_turn < 0.49) continue;
      const double turn = std::acos(std::min(cos_turn, 1.0));
      if (turn > kMaxTurn) continue;
      const double ex = cj.x - cc.x, ey = cj.y - cc.y;
      const double cost = std::sqrt(ex * ex + ey * ey) + turn;
      if (best < 0 || cost < best_cost) {
        best = j;
        best_cost = cost;
        best_dx = jx;
        best_dy = jy;
      }
    }
    if (best < 0) return count;
    used_[best] = 1;
    forward_.push_back(best);
    ++count;
    cur = best;
    dx = best_dx;
    dy = best_dy;
  }
}

bool StegerExtractor::link(Polylines* out, const cv::Point& offset) {
  const int n = static_cast<int>(candidates_.size());
  order_.resize(n);
  for (int i = 0; i < n; ++i) order_[i] = i;
  std::sort(order_.begin(), order_.end(),
            [this](int a, int b) { return candidates_[a].strength > candidates_[b].strength; });
  used_.assign(n, 0);
  // Twins: the same centre found from two neighbouring pixels. The weaker is not linked.
  for (int i = 0; i < n; ++i) {
    const Candidate& c = candidates_[i];
    for (int dy = -1; dy <= 1; ++dy) {
      for (int dx = -1; dx <= 1; ++dx) {
        const int x = c.px + dx;
        const int y = c.py + dy;
        if ((dx == 0 && dy == 0) || x < 0 || y < 0 || x >= buffer_size_.width ||
            y >= buffer_size_.height) {
          continue;
        }
        const int j = index_.at<int>(y, x);
        if (j < 0 || used_[j]) continue;
        const Candidate& o = candidates_[j];
        const double ex = o.x - c.x, ey = o.y - c.y;
        if (ex * ex + ey * ey < 0.05 * 0.05 &&
            (o.strength < c.strength || (o.strength == c.strength && j > i))) {
          used_[j] = 1;
        }
      }
    }
  }
  auto emit = [&](int i) {
    const Candidate& c = candidates_[i];
    double x = c.x, y = c.y;
    exact_step(&x, &y);
    out->push_back({x + offset.x, y + offset.y, c.amplitude / dn_scale_, c.width});
  };
  for (int start : order_) {
    if (used_[start]) continue;
    const Candidate& c = candidates_[start];
    if (c.strength < high_threshold_) break;  // sorted: no later point can start a line
    // One over the cap is enough to fail the frame; linking the rest would only cost time.
    if (stats_.linked_polylines == options_.max_linked_polylines) {
      ++stats_.linked_polylines;
      return false;
    }
    used_[start] = 1;
    forward_.clear();
    follow(start, -c.ny, c.nx);
    backward_.assign(forward_.begin(), forward_.end());
    forward_.clear();
    follow(start, c.ny, -c.nx);
    ++stats_.linked_polylines;
    out->begin_polyline();
    for (auto it = backward_.rbegin(); it != backward_.rend(); ++it) emit(*it);
    emit(start);
    for (int i : forward_) emit(i);
  }
  return true;
}

Polylines extract_stripes_steger(const cv::Mat& image, const cv::Mat& background,
                                 const StripeOptions& options) {
  StegerExtractor extractor(options);
  Polylines out;
  extractor.extract(image, background, &out);
  return out;
}

}  // namespace station::measure
