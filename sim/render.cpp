// Adaptive supersampling renderer over a camera's corner rays.
#include "sim/render.h"

#include <algorithm>
#include <array>
#include <cassert>
#include <cmath>
#include <cstring>
#include <mutex>
#include <utility>
#include <vector>

#include <opencv2/imgproc.hpp>

namespace station::sim {

namespace {

constexpr std::uint32_t kInvalidRegion = 0xffffffffu;

// Where a corner ray's hit lies against the laser sheet, as laser_near asks: within
// kLaserNearWidths of it, or beyond on the positive or the negative side; none where no sheet
// lights it (the offset is not finite).
enum SheetSide : std::uint8_t {
  kNoSheet = 0,
  kNearSheet = 1,
  kPositiveSide = 2,
  kNegativeSide = 4
};

std::uint8_t sheet_side(float offset) {
  if (!std::isfinite(offset)) return kNoSheet;
  if (std::abs(offset) < kLaserNearWidths) return kNearSheet;
  return offset > 0 ? kPositiveSide : kNegativeSide;
}

struct CornerSample {
  float ambient = 0.0f;
  std::uint32_t region = kInvalidRegion;
  std::uint8_t side = kNoSheet;
};

// A sample of a pixel: bilinear weights of its four corner rays (00, 10, 01, 11) and the
// half-pixel (0..3: x + 2 y) it falls in.
struct SamplePoint {
  std::array<double, 4> w;
  int sub = 0;
};

SamplePoint sample_at(double a, double b) {
  return {{(1 - a) * (1 - b), a * (1 - b), (1 - a) * b, a * b},
          (a < 0.5 ? 0 : 1) + (b < 0.5 ? 0 : 2)};
}

std::vector<SamplePoint> grid_pattern(int n) {
  std::vector<SamplePoint> p;
  for (int j = 0; j < n; ++j) {
    for (int i = 0; i < n; ++i) p.push_back(sample_at((i + 0.5) / n, (j + 0.5) / n));
  }
  return p;
}

// A rank-1 Fibonacci lattice in each half-pixel: n points with n distinct x and n distinct y, so
// an edge of any direction, axis-aligned ones included, is resolved to about 1/n of the
// half-pixel (Niederreiter, "Random Number Generation and Quasi-Monte Carlo Methods", SIAM
// 1992, ch. 5).
std::vector<SamplePoint> fibonacci_pattern(int n, int generator) {
  std::vector<SamplePoint> p;
  for (int sy = 0; sy < 2; ++sy) {
    for (int sx = 0; sx < 2; ++sx) {
      for (int k = 0; k < n; ++k) {
        const double fx = (k + 0.5) / n;
        const double fy = ((static_cast<long>(k) * generator) % n + 0.5) / n;
        p.push_back(sample_at(0.5 * (sx + fx), 0.5 * (sy + fy)));
      }
    }
  }
  return p;
}

bool laser_near(const CornerSample* c[4]) {
  const int sides = c[0]->side | c[1]->side | c[2]->side | c[3]->side;
  // Near, or the sheet passes between the corners.
  return (sides & kNearSheet) != 0 ||
         (sides & (kPositiveSide | kNegativeSide)) == (kPositiveSide | kNegativeSide);
}

// Two doubles in GCC's and Clang's vector extension: one SSE2 register.
using Lanes2 = double __attribute__((vector_size(2 * sizeof(double))));

// The storage behind a RayVectors (scene.h): vectors coordinate by coordinate.
struct VectorColumns {
  std::vector<double> x, y, z;

  explicit VectorColumns(size_t n) : x(n), y(n), z(n) {}
  void set(int k, const Eigen::Vector3d& v) {
    x[k] = v.x();
    y[k] = v.y();
    z[k] = v.z();
  }
  RayVectors view() const { return {x.data(), y.data(), z.data()}; }
};

// A pixel's samples: their corner weights corner by corner, w[c][k] (padded with zeros to an even
// count, for blend_directions), and the indices of each half-pixel's samples in the pattern's
// order, the order in which their radiances are summed: by_rank[j][h] is the j-th sample of
// half-pixel h (each half-pixel has as many).
struct Pattern {
  int count = 0;
  std::array<std::vector<double>, 4> w;
  std::vector<std::array<int, 4>> by_rank;
};

Pattern pattern_of(const std::vector<SamplePoint>& points) {
  Pattern p;
  p.count = static_cast<int>(points.size());
  for (std::vector<double>& w : p.w) w.assign((points.size() + 1) / 2 * 2, 0.0);
  std::array<int, 4> count = {0, 0, 0, 0};
  p.by_rank.resize(points.size() / 4);
  for (int k = 0; k < p.count; ++k) {
    for (int c = 0; c < 4; ++c) p.w[c][k] = points[k].w[c];
    const int h = points[k].sub;
    assert(count[h] < static_cast<int>(p.by_rank.size()));
    p.by_rank[count[h]++][h] = k;
  }
  return p;
}

// The directions of a pixel's samples, w0 d00 + w1 d10 + w2 d01 + w3 d11 (each coordinate the
// sum of the products left to right, as Eigen's sum of the vectors), two samples a step
// (`directions` has room for the pattern's padded count).
void blend_directions(const Pattern& p, const Eigen::Vector3d& d00, const Eigen::Vector3d& d10,
                      const Eigen::Vector3d& d01, const Eigen::Vector3d& d11,
                      VectorColumns* directions) {
  double* x = directions->x.data();
  double* y = directions->y.data();
  double* z = directions->z.data();
  const auto load = [](const double* q) {
    Lanes2 v;
    std::memcpy(&v, q, sizeof v);
    return v;
  };
  const auto store = [](double* q, const Lanes2& v) { std::memcpy(q, &v, sizeof v); };
  for (int k = 0; k < p.count; k += 2) {
    const Lanes2 w0 = load(&p.w[0][k]);
    const Lanes2 w1 = load(&p.w[1][k]);
    const Lanes2 w2 = load(&p.w[2][k]);
    const Lanes2 w3 = load(&p.w[3][k]);
    store(x + k, w0 * d00.x() + w1 * d10.x() + w2 * d01.x() + w3 * d11.x());
    store(y + k, w0 * d00.y() + w1 * d10.y() + w2 * d01.y() + w3 * d11.y());
    store(z + k, w0 * d00.z() + w1 * d10.z() + w2 * d01.z() + w3 * d11.z());
  }
}

int psf_kernel_size(double sigma) { return 2 * static_cast<int>(std::ceil(4.0 * sigma)) + 1; }

// The top-left corner of `buffer`, of `size`, CV_32F; the buffer is allocated once to `whole`.
cv::Mat corner_of(cv::Mat& buffer, cv::Size whole, cv::Size size) {
  if (buffer.size() != whole || buffer.type() != CV_32F) buffer.create(whole, CV_32F);
  return buffer(cv::Rect(cv::Point(0, 0), size));
}

// speckle_in's buffers: the whole image's noise, and the grain and pattern of the region (in
// the corners of image-sized buffers, so that regions of other sizes need no fresh pages).
struct SpeckleBuffers {
  cv::Mat noise, grain, pattern;
};

// Buffers of one thread's renders, sized once and reused: the half-pixel layers are tens of MB,
// and fresh pages cost the kernel about as much as the work of filling them.
struct Scratch {
  std::vector<CornerSample> corners;
  cv::Mat edge, near;
  cv::Mat ambient2;
  cv::Mat laser2;  // zero outside laser2_dirty
  cv::Rect laser2_dirty;
  cv::Mat blurred;
  SpeckleBuffers speckle;
  // The layers this thread last returned: the next render writes into them again where the
  // caller has let them go (fresh pages for two 5 MB layers cost the kernel more than the blur).
  cv::Mat ambient_out, laser_out;
  std::vector<float> reference_row;
};

Scratch& scratch() {
  thread_local Scratch s;
  return s;
}

// A CV_32F image of `size` for a render's result: `last`'s memory if nobody but `last` holds it
// any more, else new memory (then kept in `last` for the next render).
cv::Mat result_layer(cv::Size size, cv::Mat& last) {
  const bool released = last.u != nullptr && last.u->refcount == 1;
  if (!released || last.size() != size || last.type() != CV_32F) {
    last.release();
    last.create(size, CV_32F);
  }
  return last;
}

// The bounding box of the samples of `layer` (CV_32F) whose bits differ from `value`; empty when
// there are none. Rows equal to `value` throughout are found by memcmp.
cv::Rect differing_box(const cv::Mat& layer, float value, std::vector<float>& reference_row) {
  reference_row.assign(static_cast<size_t>(layer.cols), value);
  const size_t row_bytes = reference_row.size() * sizeof(float);
  std::uint32_t bits;
  std::memcpy(&bits, &value, sizeof bits);
  const auto differs = [bits](float v) {
    std::uint32_t b;
    std::memcpy(&b, &v, sizeof b);
    return b != bits;
  };
  int x0 = layer.cols, x1 = 0, y0 = layer.rows, y1 = 0;
  for (int y = 0; y < layer.rows; ++y) {
    const float* row = layer.ptr<float>(y);
    if (std::memcmp(row, reference_row.data(), row_bytes) == 0) continue;
    int first = 0;
    while (!differs(row[first])) ++first;
    int last = layer.cols - 1;
    while (!differs(row[last])) --last;
    x0 = std::min(x0, first);
    x1 = std::max(x1, last + 1);
    y0 = std::min(y0, y);
    y1 = y + 1;
  }
  return x1 > x0 ? cv::Rect(x0, y0, x1 - x0, y1 - y0) : cv::Rect();
}

// The part of a half-pixel layer to blur when only `box` differs from the layer's uniform value:
// the box grown by the kernel's radius and two samples more, so that the region's edge blurs to
// the uniform value's blur, on even rows and columns (whole pixels) and with its columns on
// multiples of 64: the filters' SIMD loops then split every row of it as they split the whole
// image's, and each sample is computed exactly as a blur of the whole layer computes it.
cv::Rect blur_region(const cv::Rect& box, int radius, cv::Size size) {
  const int margin = radius + 2;
  int x0 = std::max(0, box.x - margin) / 64 * 64;
  int x1 = std::min(size.width, (box.x + box.width + margin + 63) / 64 * 64);
  int y0 = std::max(0, box.y - margin) & ~1;
  int y1 = std::min(size.height, (box.y + box.height + margin + 1) & ~1);
  return {x0, y0, x1 - x0, y1 - y0};
}

// A layer's pixel image (2 x 2 means of half-pixels) after the lens blur of sigma (half-pixels,
// replicated border), as cv::GaussianBlur of the whole layer and cv::resize(INTER_AREA) give it,
// where `layer` equals `uniform` outside `box`: only the region around the box is filtered, and
// the rest of the image takes the value that the filters give a uniform neighbourhood (read off
// the region's edge, so it is the filters' own rounding). `scratch` is sized once to the layer
// and the blur written into its corner: the regions of the two layers and of the two cameras
// differ in size, and a buffer reallocated for each costs the kernel fresh pages.
cv::Mat blur_and_bin(const cv::Mat& layer, const cv::Rect& box, float uniform, double sigma,
                     cv::Mat& scratch, cv::Mat& last_result) {
  const cv::Size size(layer.cols / 2, layer.rows / 2);
  cv::Mat out = result_layer(size, last_result);
  if (box.empty() && uniform == 0.0f) {
    out = cv::Scalar(0);  // zeros blur and average to zeros
    return out;
  }
  const int radius = sigma > 0.0 ? psf_kernel_size(sigma) / 2 : 0;
  const cv::Rect roi = blur_region(box.empty() ? cv::Rect(0, 0, 1, 1) : box, radius, layer.size());
  cv::Mat blurred = corner_of(scratch, layer.size(), roi.size());
  if (sigma > 0.0) {
    const int k = psf_kernel_size(sigma);
    // A submatrix without BORDER_ISOLATED: the filter reads the layer's own samples around it.
    cv::GaussianBlur(layer(roi), blurred, cv::Size(k, k), sigma, sigma, cv::BORDER_REPLICATE);
  } else {
    layer(roi).copyTo(blurred);
  }
  const cv::Rect half(roi.x / 2, roi.y / 2, roi.width / 2, roi.height / 2);
  cv::Mat binned = out(half);
  cv::resize(blurred, binned, half.size(), 0, 0, cv::INTER_AREA);  // exact 2 x 2 mean
  if (half.size() == size) return out;
  // A pixel on a side of the region that faces the rest of the image.
  cv::Point p(0, 0);
  if (half.x == 0 && half.br().x < size.width) p.x = half.width - 1;
  if (half.width == size.width && half.y == 0) p.y = half.height - 1;
  const float value = binned.at<float>(p);
  const cv::Rect rest[4] = {{0, 0, size.width, half.y},
                            {0, half.br().y, size.width, size.height - half.br().y},
                            {0, half.y, half.x, half.height},
                            {half.br().x, half.y, size.width - half.br().x, half.height}};
  for (const cv::Rect& r : rest) {
    if (!r.empty()) out(r) = cv::Scalar(value);
  }
  return out;
}

// The speckle of `roi` of a `size` image seeded by `seed` (speckle_pattern's values there); the
// whole image's noise is drawn, to keep the random stream, but only `roi` is filtered.
cv::Mat speckle_in(cv::Size size, const cv::Rect& roi, double contrast, std::uint64_t seed,
                   SpeckleBuffers& b) {
  b.noise.create(size, CV_32F);
  cv::RNG rng(seed);
  rng.fill(b.noise, cv::RNG::NORMAL, 0.0, 1.0);
  const int k = psf_kernel_size(kSpeckleGrainSigmaPx);
  cv::Mat z = corner_of(b.grain, size, roi.size());
  cv::GaussianBlur(b.noise(roi), z, cv::Size(k, k), kSpeckleGrainSigmaPx, kSpeckleGrainSigmaPx,
                   cv::BORDER_REFLECT101);
  // Unit white noise through a separable kernel k k^T has variance (sum k_i^2)^2.
  const cv::Mat kernel = cv::getGaussianKernel(k, kSpeckleGrainSigmaPx, CV_64F);
  const double std_after = cv::sum(kernel.mul(kernel))[0];
  cv::Mat pattern = corner_of(b.pattern, size, roi.size());
  pattern = 1.0 + z * (contrast / std_after);
  cv::max(pattern, 0.0, pattern);
  return pattern;
}

}  // namespace

cv::Mat speckle_pattern(cv::Size size, double contrast, std::uint64_t seed) {
  SpeckleBuffers buffers;
  return speckle_in(size, cv::Rect(cv::Point(0, 0), size), contrast, seed, buffers);
}

RenderedScene render_clean(const CameraRays& rays, const SensorModel& sensor, const Scene& scene,
                           std::uint64_t speckle_seed) {
  const int W = rays.width();
  const int H = rays.height();
  const Eigen::Vector3d& C = rays.center();
  RenderedScene out;
  out.camera_name = rays.camera().name;
  out.sensor = sensor;

  Scratch& buffers = scratch();
  // Corner rays: one trace each.
  std::vector<CornerSample>& corners = buffers.corners;
  corners.resize(static_cast<size_t>(W + 1) * (H + 1));
  const auto at = [&](int i, int j) -> const CornerSample& { return corners[j * (W + 1) + i]; };
  const double psf = sensor.psf_sigma_px;
  const double psf_scene = std::min(psf, kLaserSceneBlurPx);  // for the laser only (render.h)
  const double psf_lens = std::sqrt(std::max(0.0, psf * psf - psf_scene * psf_scene));
  // Rows of corners in parallel (OpenCV's pool; sequential under cv::setNumThreads(0)): every
  // corner is its own trace, so the result does not depend on the split. The scene traces a
  // row's rays in one call.
  cv::parallel_for_(cv::Range(0, H + 1), [&](const cv::Range& range) {
    // A row's valid corner rays (their directions and differentials) and their places.
    const size_t row = static_cast<size_t>(W) + 1;
    VectorColumns directions(row), ddirs_du(row), ddirs_dv(row);
    RayBundle bundle;
    bundle.origin = C;
    bundle.directions = directions.view();
    bundle.ddirs_du = ddirs_du.view();
    bundle.ddirs_dv = ddirs_dv.view();
    std::vector<int> row_index(row);
    std::vector<RaySample> row_samples(row);
    const bool all_valid = rays.all_valid();
    const auto valid = [&](int i, int j) { return all_valid || rays.valid(i, j); };
    for (int j = range.start; j < range.end; ++j) {
      int n = 0;
      for (int i = 0; i <= W; ++i) {
        if (!valid(i, j)) {
          corners[j * (W + 1) + i] = CornerSample{};
          continue;
        }
        // Differentials by forward differences (backward on the last row and column); none where
        // a neighbour has no ray.
        const int i0 = i < W ? i : i - 1;
        const int j0 = j < H ? j : j - 1;
        directions.set(n, rays.corner(i, j));
        ddirs_du.set(n, valid(i0, j) && valid(i0 + 1, j)
                            ? Eigen::Vector3d(rays.corner(i0 + 1, j) - rays.corner(i0, j))
                            : Eigen::Vector3d::Zero());
        ddirs_dv.set(n, valid(i, j0) && valid(i, j0 + 1)
                            ? Eigen::Vector3d(rays.corner(i, j0 + 1) - rays.corner(i, j0))
                            : Eigen::Vector3d::Zero());
        row_index[n++] = i;
      }
      bundle.count = n;
      scene.trace_corners(bundle, psf_scene, kLaserNearWidths, row_samples.data());
      for (int k = 0; k < n; ++k) {
        const RaySample& s = row_samples[k];
        corners[j * (W + 1) + row_index[k]] = {s.ambient, s.region, sheet_side(s.laser_offset)};
      }
    }
  });
  out.stats.rays = static_cast<long long>(corners.size());

  // Pixels whose corners disagree, grown by one pixel so that an edge that clips a pixel between
  // two of its corners is caught by the neighbour whose corners it separates.
  cv::Mat& edge = buffers.edge;
  cv::Mat& near = buffers.near;
  edge.create(H, W, CV_8U);
  near.create(H, W, CV_8U);
  for (int y = 0; y < H; ++y) {
    const CornerSample* top = &at(0, y);
    const CornerSample* bottom = &at(0, y + 1);
    std::uint8_t* edge_row = edge.ptr<std::uint8_t>(y);
    std::uint8_t* near_row = near.ptr<std::uint8_t>(y);
    for (int x = 0; x < W; ++x) {
      const CornerSample* c[4] = {top + x, top + x + 1, bottom + x, bottom + x + 1};
      const bool same = c[0]->region == c[1]->region && c[0]->region == c[2]->region &&
                        c[0]->region == c[3]->region;
      edge_row[x] = same ? 0 : 1;
      near_row[x] = laser_near(c) ? 1 : 0;
    }
  }
  cv::dilate(edge, edge, cv::Mat());
  // Two pixels on either side of the sheet: the analytic blur's tail past them is below exp(-18).
  cv::dilate(near, near, cv::getStructuringElement(cv::MORPH_RECT, cv::Size(5, 5)));

  static const Pattern edge_pattern =
      pattern_of(fibonacci_pattern(kEdgeSamplesPerHalfPixel, kEdgeGenerator));
  static const Pattern laser_pattern = pattern_of(grid_pattern(kLaserGrid));

  // Both layers at half-pixel resolution (see render.h).
  cv::Mat& ambient2 = buffers.ambient2;
  cv::Mat& laser2 = buffers.laser2;
  ambient2.create(2 * H, 2 * W, CV_32F);
  if (laser2.rows != 2 * H || laser2.cols != 2 * W) {
    laser2.create(2 * H, 2 * W, CV_32F);
    laser2 = cv::Scalar(0);
  } else if (!buffers.laser2_dirty.empty()) {
    laser2(buffers.laser2_dirty) = cv::Scalar(0);
  }
  buffers.laser2_dirty = cv::Rect(0, 0, 2 * W, 2 * H);  // until the pixels below are done
  int written_x0 = W, written_x1 = 0, written_y0 = H, written_y1 = 0;  // supersampled pixels
  const auto set_half_pixels = [](cv::Mat& layer, int x, int y, const double* v) {
    float* top = layer.ptr<float>(2 * y);
    float* bottom = layer.ptr<float>(2 * y + 1);
    top[2 * x] = static_cast<float>(v[0]);
    top[2 * x + 1] = static_cast<float>(v[1]);
    bottom[2 * x] = static_cast<float>(v[2]);
    bottom[2 * x + 1] = static_cast<float>(v[3]);
  };
  // Rows of pixels in parallel, as the corners; each range counts its own statistics and box.
  std::mutex merge;
  const size_t max_samples = std::max(edge_pattern.w[0].size(), laser_pattern.w[0].size());
  cv::parallel_for_(cv::Range(0, H), [&](const cv::Range& range) {
    RenderStats stats;
    int box_x0 = W, box_x1 = 0, box_y0 = H, box_y1 = 0;
    // One pixel's sample rays and what the scene sees along them.
    VectorColumns directions(max_samples);
    std::vector<float> sample_ambient(max_samples);
    std::vector<float> sample_laser(max_samples);
    for (int y = range.start; y < range.end; ++y) {
      const auto set_ambient = [&](int x, const double* v) { set_half_pixels(ambient2, x, y, v); };
      const CornerSample* top = &at(0, y);
      const CornerSample* bottom = &at(0, y + 1);
      const std::uint8_t* edge_row = edge.ptr<std::uint8_t>(y);
      const std::uint8_t* near_row = near.ptr<std::uint8_t>(y);
      float* ambient_top = ambient2.ptr<float>(2 * y);
      float* ambient_bottom = ambient2.ptr<float>(2 * y + 1);
      for (int x = 0; x < W; ++x) {
        const CornerSample* c[4] = {top + x, top + x + 1, bottom + x, bottom + x + 1};
        if (c[0]->region == kInvalidRegion || c[1]->region == kInvalidRegion ||
            c[2]->region == kInvalidRegion || c[3]->region == kInvalidRegion) {
          // Outside the field where the camera model is invertible.
          const double zero[4] = {0, 0, 0, 0};
          set_ambient(x, zero);
          continue;
        }
        const Pattern* pattern = nullptr;
        if (edge_row[x]) {
          pattern = &edge_pattern;
          ++stats.edge_pixels;
        } else if (near_row[x]) {
          pattern = &laser_pattern;
          ++stats.laser_pixels;
        } else {
          const float v = c[0]->ambient;  // the region's radiance (scene.h)
          ambient_top[2 * x] = ambient_top[2 * x + 1] = v;
          ambient_bottom[2 * x] = ambient_bottom[2 * x + 1] = v;
          continue;
        }
        const Eigen::Vector3d& d00 = rays.corner(x, y);
        const Eigen::Vector3d& d10 = rays.corner(x + 1, y);
        const Eigen::Vector3d& d01 = rays.corner(x, y + 1);
        const Eigen::Vector3d& d11 = rays.corner(x + 1, y + 1);
        const int n = pattern->count;
        blend_directions(*pattern, d00, d10, d01, d11, &directions);
        RayBundle bundle;
        bundle.origin = C;
        bundle.ddir_du = 0.5 * ((d10 - d00) + (d11 - d01));
        bundle.ddir_dv = 0.5 * ((d01 - d00) + (d11 - d10));
        bundle.directions = directions.view();
        bundle.count = n;
        scene.trace_radiance(bundle, psf_scene, sample_ambient.data(), sample_laser.data());
        // The four half-pixels' sums side by side, each in its samples' order: eight chains of
        // additions that overlap, where one after the other they would wait on each other.
        double amb[4] = {0, 0, 0, 0};
        double las[4] = {0, 0, 0, 0};
        for (const std::array<int, 4>& rank : pattern->by_rank) {
          for (int h = 0; h < 4; ++h) {
            amb[h] += sample_ambient[rank[h]];
            las[h] += sample_laser[rank[h]];
          }
        }
        const int count = static_cast<int>(pattern->by_rank.size());
        for (int h = 0; h < 4; ++h) amb[h] /= count, las[h] /= count;
        set_ambient(x, amb);
        set_half_pixels(laser2, x, y, las);
        box_x0 = std::min(box_x0, x);
        box_x1 = std::max(box_x1, x + 1);
        box_y0 = std::min(box_y0, y);
        box_y1 = y + 1;
        stats.rays += n;
      }
    }
    const std::lock_guard<std::mutex> lock(merge);
    out.stats.edge_pixels += stats.edge_pixels;
    out.stats.laser_pixels += stats.laser_pixels;
    out.stats.rays += stats.rays;
    if (box_x1 > box_x0) {
      written_x0 = std::min(written_x0, box_x0);
      written_x1 = std::max(written_x1, box_x1);
      written_y0 = std::min(written_y0, box_y0);
      written_y1 = std::max(written_y1, box_y1);
    }
  });

  const cv::Rect written = written_x1 > written_x0 ? cv::Rect(2 * written_x0, 2 * written_y0,
                                                              2 * (written_x1 - written_x0),
                                                              2 * (written_y1 - written_y0))
                                                   : cv::Rect();
  buffers.laser2_dirty = written;  // until the supersampled pixels are zeroed below

  // The scene blurred the laser by psf_scene; the lens does the rest (render.h). Speckle
  // modulates the blurred stripe. Both layers are uniform away from the part and the stripe
  // (laser: zero), so only the regions around what differs are filtered (blur_and_bin).
  if (scene.has_laser()) {
    const cv::Rect lit =
        written.empty()
            ? cv::Rect()
            : differing_box(laser2(written), 0.0f, buffers.reference_row) + written.tl();
    cv::Mat laser =
        blur_and_bin(laser2, lit, 0.0f, 2.0 * psf_lens, buffers.blurred, buffers.laser_out);
    if (scene.speckle_contrast() > 0.0 && !lit.empty()) {
      // Only pixels near the lit ones can be non-zero; speckle multiplies zeros to zeros.
      const cv::Rect r = blur_region(lit, psf_kernel_size(2.0 * psf_lens) / 2, laser2.size());
      const cv::Rect pixels(r.x / 2, r.y / 2, r.width / 2, r.height / 2);
      cv::Mat part = laser(pixels);
      cv::multiply(
          part,
          speckle_in(laser.size(), pixels, scene.speckle_contrast(), speckle_seed, buffers.speckle),
          part);
    }
    out.laser = laser;
  }
  // laser2 back to zeros: only the supersampled pixels of the box wrote to it, a fraction of it.
  for (int y = written.y / 2; y < written.br().y / 2; ++y) {
    const std::uint8_t* edge_row = edge.ptr<std::uint8_t>(y);
    const std::uint8_t* near_row = near.ptr<std::uint8_t>(y);
    float* top = laser2.ptr<float>(2 * y);
    float* bottom = laser2.ptr<float>(2 * y + 1);
    for (int x = written.x / 2; x < written.br().x / 2; ++x) {
      if (!edge_row[x] && !near_row[x]) continue;
      top[2 * x] = top[2 * x + 1] = 0.0f;
      bottom[2 * x] = bottom[2 * x + 1] = 0.0f;
    }
  }
  buffers.laser2_dirty = cv::Rect();
  const float background = ambient2.at<float>(0, 0);
  const cv::Rect varied = differing_box(ambient2, background, buffers.reference_row);
  out.ambient = blur_and_bin(ambient2, varied, background, 2.0 * sensor.psf_sigma_px,
                             buffers.blurred, buffers.ambient_out);
  return out;
}

namespace {

// sensor_radiance: the sum of the layers in `sum` where the laser is on, the ambient layer
// itself otherwise.
const cv::Mat& radiance_into(const RenderedScene& scene, bool laser_on, cv::Mat* sum) {
  if (!laser_on || scene.laser.empty()) return scene.ambient;
  cv::add(scene.ambient, scene.laser, *sum);
  return *sum;
}

}  // namespace

cv::Mat sensor_radiance(const RenderedScene& scene, bool laser_on) {
  cv::Mat sum;
  return radiance_into(scene, laser_on, &sum);
}

cv::Mat expose(const RenderedScene& scene, std::uint64_t seed, const ExposeOptions& options) {
  thread_local cv::Mat sum;  // reused by this thread's exposures
  return expose_radiance(radiance_into(scene, options.laser_on, &sum), scene.sensor, seed,
                         options.noise_scale);
}

}  // namespace station::sim
