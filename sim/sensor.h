// The camera sensor: exposure, shot and read noise, gain, quantisation and saturation.
#pragma once

#include <cstdint>

#include <opencv2/core.hpp>

namespace station::sim {

// A linear sensor (EMVA 1288's model without dark current): a pixel collects photo-electrons at
// the scene's rate for exposure_us, with Poisson shot noise, up to full_well_e; the charge is
// converted at dn_per_electron(), Gaussian read noise is added in DN, and the value is rounded and
// clipped to [0, 2^bit_depth - 1].
struct SensorModel {
  int bit_depth = 8;             // 8, 10, 12, 14 or 16; above 8 a 16-bit sample (PNG mono16)
  double exposure_us = 1000.0;   // exposure time, microseconds
  double full_well_e = 10000.0;  // saturation charge, electrons
  double read_noise_dn = 2.0;    // RMS read noise, DN of this bit depth
  double psf_sigma_px = 0.7;     // Gaussian lens blur, pixels (0: none)
  double gain = 1.0;             // analog gain: 1 maps the full well to the largest DN

  int max_dn() const { return (1 << bit_depth) - 1; }
  double dn_per_electron() const { return gain * max_dn() / full_well_e; }
};

// True for the depths the model renders: 8, 10, 12, 14 and 16 bits.
bool supported_bit_depth(int bits);

// The sensor at another bit depth: the same electrons read as 2^bits - 1 DN at full well, and the
// read noise the same in electrons (so its DN scale with the depth). A 12-bit frame of a scene is
// then 4095 / 255 times the 8-bit one, with its own noise. Throws SimError for a depth that
// supported_bit_depth refuses.
SensorModel with_bit_depth(const SensorModel& sensor, int bits);

// The scene radiance (photo-electrons per microsecond collected by one pixel) that reads `dn` DN
// on the default sensor (8 bits, 10 000 e- full well, gain 1, 1000 us). Scenes state their default
// brightness this way, so that the numbers read as the grey levels they give.
double default_radiance_for_dn(double dn);

// Standard deviation (DN) of a pixel whose noise-free value is mean_dn, before quantisation:
// sqrt(dn_per_electron * mean_dn + read_noise_dn^2) (shot noise plus read noise).
double noise_std_dn(const SensorModel& sensor, double mean_dn);

// Below this many electrons shot noise is drawn from the Poisson law itself; above it from the
// Gaussian with the same mean and variance, which is indistinguishable there and much faster.
inline constexpr double kExactPoissonBelowElectrons = 30.0;

// One exposure of a radiance image (CV_32FC1, e-/us per pixel): CV_8UC1 for 8 bits, CV_16UC1
// holding 0..2^bit_depth - 1 above. The noise
// (shot and read) is scaled by noise_scale; 0 gives the noise-free image, rounded and saturated
// only. Repeatable: the same seed gives the same image.
cv::Mat expose_radiance(const cv::Mat& radiance_e_per_us, const SensorModel& sensor,
                        std::uint64_t seed, double noise_scale = 1.0);

// The noise-free value in DN before rounding, as CV_32FC1 (for tests and truth).
cv::Mat mean_dn(const cv::Mat& radiance_e_per_us, const SensorModel& sensor);

}  // namespace station::sim
