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

// Vectors of many rays, coordinate by coordinate (ray k's is (x[k], y[k], z[k])), so that a scene
// can load consecutive rays into vector registers.
struct RayVectors {
  const double* x = nullptr;
  const double* y = nullptr;
  const double* z = nullptr;

  Eigen::Vector3d operator[](int k) const { return {x[k], y[k], z[k]}; }
  bool empty() const { return x == nullptr; }
};

// Rays from one origin, each with its own direction: a pixel's samples, which share their
// differentials (ddir_du, ddir_dv), or a row of the renderer's pixel-corner rays, which have
// their own (ddirs_du, ddirs_dv).
struct RayBundle {
  Eigen::Vector3d origin = Eigen::Vector3d::Zero();
  RayVectors directions;
  int count = 0;
  Eigen::Vector3d ddir_du = Eigen::Vector3d::Zero();
  Eigen::Vector3d ddir_dv = Eigen::Vector3d::Zero();
  RayVectors ddirs_du, ddirs_dv;  // empty: ddir_du and ddir_dv for every ray
};

class Scene {
 public:
  virtual ~Scene() = default;
  virtual std::string name() const = 0;
  // What the ray origin + t direction, t > 0, sees (direction need not be unit). The ambient
  // radiance is the sharp one (the renderer blurs it); the laser radiance is returned already
  // blurred by a Gaussian PSF of psf_sigma_px (where the ray has differentials).
  virtual RaySample trace(const Ray& ray, double psf_sigma_px) const = 0;

  // What the renderer keeps of its pixels' corner rays: trace()'s region, ambient radiance and t
  // of each, and its laser_offset wherever that is within near_widths of the sheet; beyond, the
  // offset may be rounded otherwise (the renderer only asks on which side it is, and that it is
  // far). The laser radiance is unspecified. One call per row of corners, so that a scene can
  // take what the rays share out of its loop.
  virtual void trace_corners(const RayBundle& rays, double psf_sigma_px, double near_widths,
                             RaySample* samples) const {
    (void)near_widths;
    trace_each(rays, psf_sigma_px, [samples](int k, const RaySample& s) { samples[k] = s; });
  }

  // What the renderer keeps of a pixel's samples: trace()'s ambient and laser radiance of each
  // ray of the bundle, bit for bit, into ambient[k] and laser[k]. One call per pixel, so that a
  // scene can take what the rays share out of its loop.
  virtual void trace_radiance(const RayBundle& rays, double psf_sigma_px, float* ambient,
                              float* laser) const {
    trace_each(rays, psf_sigma_px, [ambient, laser](int k, const RaySample& s) {
      ambient[k] = s.ambient;
      laser[k] = s.laser;
    });
  }
  virtual bool has_laser() const { return false; }
  // Contrast (std / mean) of the multiplicative speckle of the laser light, 0 for none.
  virtual double speckle_contrast() const { return 0.0; }

 private:
  // trace() of each ray of the bundle, handed to take(k, sample).
  template <typename Take>
  void trace_each(const RayBundle& rays, double psf_sigma_px, const Take& take) const {
    Ray ray;
    ray.origin = rays.origin;
    ray.ddir_du = rays.ddir_du;
    ray.ddir_dv = rays.ddir_dv;
    for (int k = 0; k < rays.count; ++k) {
      ray.direction = rays.directions[k];
      if (!rays.ddirs_du.empty()) ray.ddir_du = rays.ddirs_du[k];
      if (!rays.ddirs_dv.empty()) ray.ddir_dv = rays.ddirs_dv[k];
      take(k, trace(ray, psf_sigma_px));
    }
  }
};

}  // namespace station::sim
