// The calibration target scene: plates printed with dots or a checkerboard, on a dim background.
#pragma once

#include <vector>

#include "calib/target.h"
#include "sim/scene.h"
#include "sim/sensor.h"

namespace station::sim {

// Black features on a white plate (the usual printed or ceramic calibration plate): black dots,
// or the black squares of calib/target_file.h's checkerboard convention.
struct TargetLook {
  double white_e_per_us = default_radiance_for_dn(200.0);
  double black_e_per_us = default_radiance_for_dn(20.0);
  double background_e_per_us = default_radiance_for_dn(10.0);
};

enum TargetRegion : std::uint32_t { kTargetBackground = 0, kTargetWhite = 1, kTargetBlack = 2 };

// A plate's extent in its (u, v) coordinates (mm).
struct PlateExtent {
  double u_min = 0, u_max = 0, v_min = 0, v_max = 0;
};

// Each plane of the target is a thin plate seen alike from both sides (the file gives no
// front side). Dots: the plate is the grid's bounding box grown by one pitch on every side.
// Corners: the checkerboard's squares (one pitch past the grid on every side) plus a white
// border of half a pitch. Either way it reaches down to the plane's origin (u = 0, v = 0) at
// least, so that the paper target's two plates meet along their common edge. Plates hide each
// other where they overlap.
PlateExtent plate_extent(const calib::Target& target, const calib::TargetPlane& plane);

class TargetScene : public Scene {
 public:
  explicit TargetScene(calib::Target target, TargetLook look = {});

  std::string name() const override { return "target"; }
  RaySample trace(const Ray& ray, double psf_sigma_px) const override;

  const calib::Target& target() const { return target_; }
  const TargetLook& look() const { return look_; }

 private:
  struct Plate {
    calib::TargetPlane plane;
    Eigen::Vector3d normal;
    PlateExtent extent;
  };
  std::uint32_t classify(const Plate& plate, double u, double v) const;

  calib::Target target_;
  TargetLook look_;
  std::vector<Plate> plates_;
};

}  // namespace station::sim
