// The scene renderer: a camera's clean radiance image of a scene, and exposures of it.
#pragma once

#include <cstdint>
#include <string>

#include <opencv2/core.hpp>

#include "sim/camera_rays.h"
#include "sim/scene.h"
#include "sim/sensor.h"

namespace station::sim {

// Supersampling of pixels that the corner rays show not to be uniform.
// Where regions differ: a Fibonacci lattice of 55 points (generator 34) in each half-pixel.
inline constexpr int kEdgeSamplesPerHalfPixel = 55;
inline constexpr int kEdgeGenerator = 34;
// Where the laser sheet passes: a 16 x 16 grid, 8 x 8 in each half-pixel.
inline constexpr int kLaserGrid = 16;
inline constexpr double kLaserNearWidths = 3.5;  // "near": within 3.5 half-widths, exp(-24.5)
// The part of the lens blur (sigma, px) that the scene applies to the laser analytically; the
// rest is a convolution of the laser layer (see render_clean). The analytic widening is exact only
// where the sheet's image width is constant over it, which it is not where a camera sees the part
// at a grazing angle: 0.25 px (before 2026-12-25) moved the points there by +0.004 mm; 0.05 px
// agrees with 0.02 px on 32 x 32 samples to 0.0001 mm of diameter (docs/simulator.md, "How an
// image is rendered").
inline constexpr double kLaserSceneBlurPx = 0.05;
// Speckle grain: white noise blurred by this Gaussian, so its autocorrelation is a Gaussian of
// sigma kSpeckleGrainSigmaPx * sqrt(2), about one pixel (the grain of a lens of about f/8 at
// these pixel sizes).
inline constexpr double kSpeckleGrainSigmaPx = 0.7;

struct RenderStats {
  int edge_pixels = 0;
  int laser_pixels = 0;
  long long rays = 0;  // rays traced, corner rays included
};

// The noise-free image of a scene, before the sensor: what the sim camera re-exposes for every
// frame of a static scene. Both layers are photo-electron rates per pixel (CV_32FC1, e-/us),
// integrated over the pixel's area, speckled (laser) and blurred by the lens PSF.
struct RenderedScene {
  std::string camera_name;
  SensorModel sensor;
  cv::Mat ambient;  // the laser-off image
  cv::Mat laser;    // the laser's addition; empty if the scene has no laser
  RenderStats stats;
};

// Renders one camera's view. Each pixel is the mean radiance over its area: exact for pixels
// whose 4 x 4 neighbourhood of corner rays sees one region and no laser (a region's radiance is
// constant), 16 x 16 samples within two pixels of the laser sheet, 4 x 55 samples where regions
// meet (edges resolved to 1/220 of a pixel's area).
//
// Both layers are integrated over half-pixels, blurred at that resolution with the Gaussian PSF
// of sensor.psf_sigma_px (cv::GaussianBlur, replicated border) and averaged 2 x 2 into pixels:
// lens blur, then integration over the pixel, as in a camera, since blurring after full-pixel
// integration locks edges to pixel centres. The laser sheet is narrower than a pixel, so the
// scene first widens it analytically by kLaserSceneBlurPx, enough for the laser's samples to hold
// it (CylinderScene::laser_at), and the rest of the PSF, sqrt(psf^2 - kLaserSceneBlurPx^2),
// is a convolution: a lens blurs in two dimensions, which pulls a curved stripe's ridge towards
// its centre of curvature by (blur variance) x curvature / 2. The laser layer is then multiplied
// by the speckle pattern, seeded by speckle_seed: speckle belongs to the scene, not to the
// exposure. docs/simulator.md ("How an image is rendered") has the figures, and why the blur
// is split between the scene and the convolution.
RenderedScene render_clean(const CameraRays& rays, const SensorModel& sensor, const Scene& scene,
                           std::uint64_t speckle_seed);

// The multiplicative speckle pattern (CV_32FC1, mean 1, std `contrast` before clamping at 0):
// white Gaussian noise blurred to a grain of about a pixel, scaled to unit variance.
cv::Mat speckle_pattern(cv::Size size, double contrast, std::uint64_t seed);

struct ExposeOptions {
  double noise_scale = 1.0;  // 0: noise-free (rounded and saturated only)
  bool laser_on = true;
};

// The radiance that reaches the sensor: ambient, plus laser when on.
cv::Mat sensor_radiance(const RenderedScene& scene, bool laser_on);

// One frame: fresh shot and read noise on the clean image (expose_radiance with scene.sensor).
cv::Mat expose(const RenderedScene& scene, std::uint64_t seed, const ExposeOptions& options = {});

}  // namespace station::sim
