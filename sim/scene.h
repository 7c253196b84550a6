// What the renderer asks of a scene: the radiance seen along a ray.
#pragma once

#include <cstdint>
#include <limits>
#include <string>

#include <Eigen/Core>

namespace station::sim {

// What a ray sees. Radiances are photo-electron rates of one pixel (e-/us, see
// default_radiance_for_dn in sim/sensor.h).
struct RaySample {
  // Ambient (laser-independent) radiance. It is constant within a region, and two samples with
  // the same region have the same ambient radiance: the renderer relies on this to integrate
  // pixels whose corners all see one region exactly, without supersampling.
  float ambient = 0.0f;
  // Laser radiance (before speckle).
  float laser = 0.0f;
  std::uint32_t region = 0;
  // Signed distance of the hit point from the laser sheet's central plane in 1/e^2 half-widths
  // of the (blurred) stripe; infinity where no sheet lights the surface. The renderer
  // supersamples pixels near the sheet.
  float laser_offset = std::numeric_limits<float>::infinity();
  // Hit point = origin + t * direction; infinity for a ray that hits nothing (background).
  double t = std::numeric_limits<double>::infinity();
};

// A camera ray with its differentials: the change of the direction per pixel along the image's
// u and v (Igehy, "Tracing Ray Differentials", SIGGRAPH 1999). They give a scene the size of a
// pixel where the ray lands, so that it can draw features narrower than a pixel (the laser
// sheet) already blurred by the lens. Zero differentials: no footprint known.
struct Ray {
  Eigen::Vector3d origin = Eigen::Vector3d::Zero();
  Eigen::Vector3d direction = Eigen::Vector3d::UnitZ();
  Eigen::Vector3d ddir_du = Eigen::Vector3d::Zero();
  Eigen::Vector3d ddir_dv = Eigen::Vector3d::Zero();
};

class Scene {
 public:
  virtual ~Scene() = default;
  virtual std::string name() const = 0;
  // What the ray origin + t direction, t > 0, sees (direction need not be unit). The ambient
  // radiance is the sharp one (the renderer blurs it); the laser radiance is returned already
  // blurred by a Gaussian PSF of psf_sigma_px (where the ray has differentials).
  virtual RaySample trace(const Ray& ray, double psf_sigma_px) const = 0;
  virtual bool has_laser() const { return false; }
  // Contrast (std / mean) of the multiplicative speckle of the laser light, 0 for none.
  virtual double speckle_contrast() const { return 0.0; }
};

}  // namespace station::sim
