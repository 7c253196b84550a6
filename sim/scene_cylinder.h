// The measurement scene: a cylindrical part crossed by a line laser, on a dim background.
#pragma once

#include <Eigen/Core>

#include "sim/scene.h"
#include "sim/sensor.h"

namespace station::sim {

struct CylinderPart {
  double diameter_mm = 101.417;  // the seed paper's part (sec. 4.2: mean of 9 measurements)
  Eigen::Vector3d axis_point{70.0, 120.0, 70.0};  // centre of the part, world (target) frame, mm
  Eigen::Vector3d axis_direction{0.0, 1.0, 0.0};  // unit
  double length_mm = 200.0;  // flat end caps at axis_point +- length/2 along the axis
};

// A line laser: a fan of light from `source` spread in its central plane (through the source,
// with unit normal `normal`), with a Gaussian profile across the plane. On a surface point X with
// unit normal n at distance d from the central plane, the irradiance and so the (Lambertian)
// radiance is
//   peak * exp(-2 d^2 / w^2) * max(0, n . l) * reference_distance_mm / |source - X|,
// with w = width_mm / 2 the 1/e^2 half-width and l the unit vector from X to the source (the fan
// spreads in one dimension, so its irradiance falls as 1 / distance). The sheet lights only the
// part; the background is far and dark to it.
struct LaserSheet {
  Eigen::Vector3d source{290.0, 120.0, 520.0};
  Eigen::Vector3d normal{0.0, 1.0, 0.0};
  double width_mm = 0.3;  // 1/e^2 full width of the sheet
  // Radiance of the sheet's centre on a surface facing the source at reference_distance_mm.
  double peak_e_per_us = default_radiance_for_dn(620.0);
  double reference_distance_mm = 500.0;
  // Laser speckle: the contrast (std / mean) of a multiplicative pattern correlated over about a
  // pixel in the image (render.h's speckle_pattern), which is what the stripe's peak shows.
  double speckle_contrast = 0.10;
};

// Ambient (laser-off) radiances.
struct CylinderLook {
  double surface_e_per_us = default_radiance_for_dn(20.0);
  double cap_e_per_us = default_radiance_for_dn(15.0);
  double background_e_per_us = default_radiance_for_dn(8.0);
};

struct CylinderSceneParams {
  CylinderPart part;
  LaserSheet laser;
  CylinderLook look;
  double laser_tilt_deg = 0.0;  // bookkeeping: the tilt applied by tilt_laser()
};

enum CylinderRegion : std::uint32_t {
  kCylinderBackground = 0,
  kCylinderSurface = 1,
  kCylinderCap = 2,
};

// The default scene for the paper rig. The part lies along the baseline direction (world Y)
// where the target was, and the laser sheet is the plane y = 120 mm perpendicular to it, so the
// stripe crosses the epipolar lines (which run along the baseline) instead of following them.
// The laser sits 500 mm from the axis in that plane, 30 degrees above the cameras' direction
// around the axis: the part's lit side and the side both cameras see overlap by about 140
// degrees of arc (the paper's figure). `diameter_mm` sets the part; `laser_tilt_deg` rolls the
// laser about its central ray (tilt_laser).
CylinderSceneParams default_cylinder_scene(double diameter_mm = 101.417,
                                           double laser_tilt_deg = 0.0);

// Rolls the laser about its central ray (source to the axis point) by tilt_deg: the sheet still
// passes through the axis point but cuts the part obliquely, so the lit section becomes an
// ellipse with minor axis the diameter and major axis diameter / cos(tilt) (for a sheet that
// started perpendicular to the axis).
CylinderSceneParams tilt_laser(const CylinderSceneParams& scene, double tilt_deg);

class CylinderScene : public Scene {
 public:
  explicit CylinderScene(const CylinderSceneParams& params);

  std::string name() const override { return "cylinder"; }
  RaySample trace(const Ray& ray, double psf_sigma_px) const override;
  // Both cast several rays at once and skip the stripe's work where a hit is far from the sheet
  // (scene_cylinder.cpp).
  void trace_corners(const RayBundle& rays, double psf_sigma_px, double near_widths,
                     RaySample* samples) const override;
  void trace_radiance(const RayBundle& rays, double psf_sigma_px, float* ambient,
                      float* laser) const override;
  bool has_laser() const override { return true; }
  double speckle_contrast() const override { return params_.laser.speckle_contrast; }

  const CylinderSceneParams& params() const { return params_; }
  // Laser radiance where `ray` meets the surface at ray.origin + t ray.direction, with unit normal
  // n, blurred by the PSF, and the offset from the central plane in 1/e^2 half-widths of the
  // blurred stripe (infinity where the sheet does not light the surface).
  //
  // The sheet is thinner than a pixel (0.3 mm is about 1 px at 600 mm), too thin for the
  // renderer's samples to hold, so the renderer asks for a small blur here (kLaserSceneBlurPx)
  // and convolves the rest (render.h). The ray differentials give the sheet's width in the
  // image, |grad d| = mm of distance d from the central plane per pixel, and the blurred
  // cross-section of a Gaussian line is a Gaussian of sigma^2 = sigma_line^2 + sigma_psf^2 with
  // the same integral (the blur along the stripe changes nothing but its ends). The irradiance
  // is taken where the blurred sample's light comes from, nearer the sheet's centre than the
  // sample (see the definition).
  float laser_at(const Ray& ray, double t, const Eigen::Vector3d& n, double psf_sigma_px,
                 float* offset) const;

 private:
  CylinderSceneParams params_;  // axis and sheet normal unit
};

}  // namespace station::sim
