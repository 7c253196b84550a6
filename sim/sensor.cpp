// Sensor exposure: electrons, shot noise, read noise, conversion, quantisation.
#include "sim/sensor.h"

#include <algorithm>
#include <cmath>
#include <random>
#include <string>

#include "sim/error.h"
#include "sim/seed.h"

namespace station::sim {

bool supported_bit_depth(int bits) {
  return bits == 8 || bits == 10 || bits == 12 || bits == 14 || bits == 16;
}

SensorModel with_bit_depth(const SensorModel& sensor, int bits) {
  if (!supported_bit_depth(bits)) {
    throw SimError("sensor bit depth " + std::to_string(bits) + " is not one of 8, 10, 12, 14, 16");
  }
  SensorModel out = sensor;
  out.bit_depth = bits;
  out.read_noise_dn = sensor.read_noise_dn * out.max_dn() / static_cast<double>(sensor.max_dn());
  return out;
}

double default_radiance_for_dn(double dn) {
  const SensorModel s;
  return dn / s.dn_per_electron() / s.exposure_us;
}

double noise_std_dn(const SensorModel& sensor, double mean_dn) {
  const double g = sensor.dn_per_electron();
  return std::sqrt(g * std::max(mean_dn, 0.0) + sensor.read_noise_dn * sensor.read_noise_dn);
}

cv::Mat mean_dn(const cv::Mat& radiance_e_per_us, const SensorModel& sensor) {
  CV_Assert(radiance_e_per_us.type() == CV_32FC1);
  cv::Mat electrons;
  radiance_e_per_us.convertTo(electrons, CV_32F, sensor.exposure_us);
  // The well clips the charge, whatever the gain does afterwards.
  cv::min(electrons, sensor.full_well_e, electrons);
  cv::max(electrons, 0.0, electrons);
  cv::Mat dn;
  electrons.convertTo(dn, CV_32F, sensor.dn_per_electron());
  return dn;
}

namespace {

// Buffers of one thread's exposures, sized once and reused: each is a frame of floats, and fresh
// pages for them cost the kernel more than the arithmetic.
struct ExposeScratch {
  cv::Mat electrons, z, sd, noisy, read, dn;
};

ExposeScratch& expose_scratch() {
  thread_local ExposeScratch s;
  return s;
}

}  // namespace

cv::Mat expose_radiance(const cv::Mat& radiance_e_per_us, const SensorModel& sensor,
                        std::uint64_t seed, double noise_scale) {
  CV_Assert(radiance_e_per_us.type() == CV_32FC1);
  CV_Assert(supported_bit_depth(sensor.bit_depth));
  const int depth = sensor.bit_depth == 8 ? CV_8U : CV_16U;
  const double g = sensor.dn_per_electron();
  ExposeScratch& b = expose_scratch();
  cv::Mat& electrons = b.electrons;
  radiance_e_per_us.convertTo(electrons, CV_32F, sensor.exposure_us);
  cv::max(electrons, 0.0, electrons);
  cv::Mat& dn = b.dn;
  if (noise_scale > 0.0) {
    // Shot noise: mean + scale * (draw - mean), the draw Gaussian with variance = mean.
    cv::RNG rng(derive_seed(seed, "shot"));
    cv::Mat& z = b.z;
    z.create(electrons.size(), CV_32F);
    rng.fill(z, cv::RNG::NORMAL, 0.0, 1.0);
    cv::Mat& sd = b.sd;
    cv::sqrt(electrons, sd);
    cv::Mat& noisy = b.noisy;
    noisy = sd.mul(z, noise_scale);
    noisy += electrons;
    // Few-electron pixels (dark background) get the exact Poisson law.
    std::mt19937_64 poisson_rng(derive_seed(seed, "poisson"));
    for (int y = 0; y < electrons.rows; ++y) {
      const float* e = electrons.ptr<float>(y);
      float* n = noisy.ptr<float>(y);
      for (int x = 0; x < electrons.cols; ++x) {
        if (e[x] < kExactPoissonBelowElectrons) {
          std::poisson_distribution<int> poisson(std::max(e[x], 1e-6f));
          n[x] = static_cast<float>(e[x] + noise_scale * (poisson(poisson_rng) - e[x]));
        }
      }
    }
    cv::min(noisy, sensor.full_well_e, noisy);
    cv::max(noisy, 0.0, noisy);
    cv::Mat& read = b.read;
    read.create(electrons.size(), CV_32F);
    cv::RNG read_rng(derive_seed(seed, "read"));
    read_rng.fill(read, cv::RNG::NORMAL, 0.0, noise_scale * sensor.read_noise_dn);
    dn = noisy * g + read;
  } else {
    cv::min(electrons, sensor.full_well_e, electrons);
    dn = electrons * g;
  }
  // convertTo rounds to nearest and saturates to the type's range; a depth short of the type's
  // clips at max_dn first (which rounds to itself).
  if (sensor.bit_depth != 8 && sensor.bit_depth != 16) cv::min(dn, sensor.max_dn(), dn);
  cv::Mat out;
  dn.convertTo(out, depth);
  return out;
}

}  // namespace station::sim
