// Adaptive supersampling renderer over a camera's corner rays.
#include "sim/render.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <vector>

#include <opencv2/imgproc.hpp>

namespace station::sim {

namespace {

constexpr std::uint32_t kInvalidRegion = 0xffffffffu;

struct CornerSample {
  float ambient = 0.0f;
  float laser = 0.0f;
  float offset = 0.0f;
  std::uint32_t region = kInvalidRegion;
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
  bool pos = false;
  bool neg = false;
  for (int k = 0; k < 4; ++k) {
    const float o = c[k]->offset;
    if (!std::isfinite(o)) continue;
    if (std::abs(o) < kLaserNearWidths) return true;
    (o > 0 ? pos : neg) = true;
  }
  return pos && neg;  // the sheet passes between the corners
}

int psf_kernel_size(double sigma) { return 2 * static_cast<int>(std::ceil(4.0 * sigma)) + 1; }

void blur(cv::Mat& image, double sigma) {
  if (sigma <= 0.0) return;
  const int k = psf_kernel_size(sigma);
  cv::GaussianBlur(image, image, cv::Size(k, k), sigma, sigma, cv::BORDER_REPLICATE);
}

}  // namespace

cv::Mat speckle_pattern(cv::Size size, double contrast, std::uint64_t seed) {
  cv::Mat z(size, CV_32F);
  cv::RNG rng(seed);
  rng.fill(z, cv::RNG::NORMAL, 0.0, 1.0);
  const int k = psf_kernel_size(kSpeckleGrainSigmaPx);
  cv::GaussianBlur(z, z, cv::Size(k, k), kSpeckleGrainSigmaPx, kSpeckleGrainSigmaPx,
                   cv::BORDER_REFLECT101);
  // Unit white noise through a separable kernel k k^T has variance (sum k_i^2)^2.
  const cv::Mat kernel = cv::getGaussianKernel(k, kSpeckleGrainSigmaPx, CV_64F);
  const double std_after = cv::sum(kernel.mul(kernel))[0];
  cv::Mat pattern = 1.0 + z * (contrast / std_after);
  cv::max(pattern, 0.0, pattern);
  return pattern;
}

RenderedScene render_clean(const CameraRays& rays, const SensorModel& sensor, const Scene& scene,
                           std::uint64_t speckle_seed) {
  const int W = rays.width();
  const int H = rays.height();
  const Eigen::Vector3d& C = rays.center();
  RenderedScene out;
  out.camera_name = rays.camera().name;
  out.sensor = sensor;

  // Corner rays: one trace each.
  std::vector<CornerSample> corners(static_cast<size_t>(W + 1) * (H + 1));
  const auto at = [&](int i, int j) -> const CornerSample& { return corners[j * (W + 1) + i]; };
  const double psf = sensor.psf_sigma_px;
  const double psf_scene = std::min(psf, kLaserSceneBlurPx);  // for the laser only (render.h)
  const double psf_lens = std::sqrt(std::max(0.0, psf * psf - psf_scene * psf_scene));
  for (int j = 0; j <= H; ++j) {
    for (int i = 0; i <= W; ++i) {
      if (!rays.valid(i, j)) continue;
      // Differentials by forward differences (backward on the last row and column); none where
      // a neighbour has no ray.
      const int i0 = i < W ? i : i - 1;
      const int j0 = j < H ? j : j - 1;
      Ray ray;
      ray.origin = C;
      ray.direction = rays.corner(i, j);
      if (rays.valid(i0, j) && rays.valid(i0 + 1, j)) {
        ray.ddir_du = rays.corner(i0 + 1, j) - rays.corner(i0, j);
      }
      if (rays.valid(i, j0) && rays.valid(i, j0 + 1)) {
        ray.ddir_dv = rays.corner(i, j0 + 1) - rays.corner(i, j0);
      }
      const RaySample s = scene.trace(ray, psf_scene);
      corners[j * (W + 1) + i] = {s.ambient, s.laser, s.laser_offset, s.region};
    }
  }
  out.stats.rays = static_cast<long long>(corners.size());

  // Pixels whose corners disagree, grown by one pixel so that an edge that clips a pixel between
  // two of its corners is caught by the neighbour whose corners it separates.
  cv::Mat edge(H, W, CV_8U, cv::Scalar(0));
  cv::Mat near(H, W, CV_8U, cv::Scalar(0));
  for (int y = 0; y < H; ++y) {
    for (int x = 0; x < W; ++x) {
      const CornerSample* c[4] = {&at(x, y), &at(x + 1, y), &at(x, y + 1), &at(x + 1, y + 1)};
      const bool same = c[0]->region == c[1]->region && c[0]->region == c[2]->region &&
                        c[0]->region == c[3]->region;
      if (!same) edge.at<std::uint8_t>(y, x) = 1;
      if (laser_near(c)) near.at<std::uint8_t>(y, x) = 1;
    }
  }
  cv::dilate(edge, edge, cv::Mat());
  // Two pixels on either side of the sheet: the analytic blur's tail past them is below exp(-18).
  cv::dilate(near, near, cv::getStructuringElement(cv::MORPH_RECT, cv::Size(5, 5)));

  static const std::vector<SamplePoint> edge_pattern =
      fibonacci_pattern(kEdgeSamplesPerHalfPixel, kEdgeGenerator);
  static const std::vector<SamplePoint> laser_pattern = grid_pattern(kLaserGrid);

  // Both layers at half-pixel resolution (see render.h).
  cv::Mat ambient2(2 * H, 2 * W, CV_32F);
  cv::Mat laser2(2 * H, 2 * W, CV_32F, cv::Scalar(0));
  const auto set_half_pixels = [](cv::Mat& layer, int x, int y, const double* v) {
    float* top = layer.ptr<float>(2 * y);
    float* bottom = layer.ptr<float>(2 * y + 1);
    top[2 * x] = static_cast<float>(v[0]);
    top[2 * x + 1] = static_cast<float>(v[1]);
    bottom[2 * x] = static_cast<float>(v[2]);
    bottom[2 * x + 1] = static_cast<float>(v[3]);
  };
  for (int y = 0; y < H; ++y) {
    const auto set_ambient = [&](int x, const double* v) { set_half_pixels(ambient2, x, y, v); };
    for (int x = 0; x < W; ++x) {
      const CornerSample* c[4] = {&at(x, y), &at(x + 1, y), &at(x, y + 1), &at(x + 1, y + 1)};
      if (c[0]->region == kInvalidRegion || c[1]->region == kInvalidRegion ||
          c[2]->region == kInvalidRegion || c[3]->region == kInvalidRegion) {
        // Outside the field where the camera model is invertible.
        const double zero[4] = {0, 0, 0, 0};
        set_ambient(x, zero);
        continue;
      }
      const std::vector<SamplePoint>* pattern = nullptr;
      if (edge.at<std::uint8_t>(y, x)) {
        pattern = &edge_pattern;
        ++out.stats.edge_pixels;
      } else if (near.at<std::uint8_t>(y, x)) {
        pattern = &laser_pattern;
        ++out.stats.laser_pixels;
      } else {
        const double v[4] = {c[0]->ambient, c[0]->ambient, c[0]->ambient, c[0]->ambient};
        set_ambient(x, v);
        continue;
      }
      const Eigen::Vector3d& d00 = rays.corner(x, y);
      const Eigen::Vector3d& d10 = rays.corner(x + 1, y);
      const Eigen::Vector3d& d01 = rays.corner(x, y + 1);
      const Eigen::Vector3d& d11 = rays.corner(x + 1, y + 1);
      Ray ray;
      ray.origin = C;
      ray.ddir_du = 0.5 * ((d10 - d00) + (d11 - d01));
      ray.ddir_dv = 0.5 * ((d01 - d00) + (d11 - d10));
      double amb[4] = {0, 0, 0, 0};
      double las[4] = {0, 0, 0, 0};
      int count[4] = {0, 0, 0, 0};
      for (const SamplePoint& p : *pattern) {
        ray.direction = p.w[0] * d00 + p.w[1] * d10 + p.w[2] * d01 + p.w[3] * d11;
        const RaySample s = scene.trace(ray, psf_scene);
        amb[p.sub] += s.ambient;
        las[p.sub] += s.laser;
        ++count[p.sub];
      }
      for (int k = 0; k < 4; ++k) amb[k] /= count[k], las[k] /= count[k];
      set_ambient(x, amb);
      set_half_pixels(laser2, x, y, las);
      out.stats.rays += static_cast<long long>(pattern->size());
    }
  }

  // The scene blurred the laser by psf_scene; the lens does the rest (render.h). Speckle
  // modulates the blurred stripe.
  if (scene.has_laser()) {
    blur(laser2, 2.0 * psf_lens);
    cv::Mat laser;
    cv::resize(laser2, laser, cv::Size(W, H), 0, 0, cv::INTER_AREA);  // exact 2 x 2 mean
    if (scene.speckle_contrast() > 0.0) {
      laser = laser.mul(speckle_pattern(laser.size(), scene.speckle_contrast(), speckle_seed));
    }
    out.laser = laser;
  }
  blur(ambient2, 2.0 * sensor.psf_sigma_px);
  cv::resize(ambient2, out.ambient, cv::Size(W, H), 0, 0, cv::INTER_AREA);  // exact 2 x 2 mean
  return out;
}

cv::Mat sensor_radiance(const RenderedScene& scene, bool laser_on) {
  if (laser_on && !scene.laser.empty()) return scene.ambient + scene.laser;
  return scene.ambient;
}

cv::Mat expose(const RenderedScene& scene, std::uint64_t seed, const ExposeOptions& options) {
  return expose_radiance(sensor_radiance(scene, options.laser_on), scene.sensor, seed,
                         options.noise_scale);
}

}  // namespace station::sim
