// The renderer's reused buffers and partial filtering: a render does not depend on what the thread
// rendered before, and the laser's speckle is the whole image's speckle_pattern.
#include <cstring>
#include <thread>

#include <gtest/gtest.h>

#include "calib/target.h"
#include "sim/render.h"
#include "sim/rig_file.h"
#include "sim/scene_cylinder.h"
#include "sim/scene_target.h"

namespace station::sim {
namespace {

// Equal bit for bit (cv::norm would take -0 for 0).
bool same_bits(const cv::Mat& a, const cv::Mat& b) {
  if (a.size() != b.size() || a.type() != b.type()) return false;
  for (int y = 0; y < a.rows; ++y) {
    if (std::memcmp(a.ptr(y), b.ptr(y), a.cols * a.elemSize()) != 0) return false;
  }
  return true;
}

// Scenario: the paper rig's left camera renders the cylinder, then the dot target (another
// stripe-free layer over the same buffers), then the cylinder again; another thread renders the
// cylinder with its own buffers. Every cylinder render is the first one, bit for bit.
TEST(RenderRegions, RendersDoNotDependOnThePreviousOnes) {
  const SimRig rig = default_rig();
  const CameraRays rays(rig.left.camera);
  const CylinderScene part(default_cylinder_scene());
  const TargetScene target(calib::paper_target(calib::TargetFeature::kDots));
  const RenderedScene first = render_clean(rays, rig.left.sensor, part, 3);
  const RenderedScene dots = render_clean(rays, rig.left.sensor, target, 3);
  EXPECT_TRUE(dots.laser.empty());
  const RenderedScene again = render_clean(rays, rig.left.sensor, part, 3);
  RenderedScene other;
  std::thread([&] { other = render_clean(rays, rig.left.sensor, part, 3); }).join();
  for (const RenderedScene* r : std::initializer_list<const RenderedScene*>{&again, &other}) {
    EXPECT_TRUE(same_bits(first.ambient, r->ambient));
    EXPECT_TRUE(same_bits(first.laser, r->laser));
  }
  // The stripe and the part are there: the layers are not uniform.
  double lo = 0.0, hi = 0.0;
  cv::minMaxLoc(first.laser, &lo, &hi);
  EXPECT_EQ(lo, 0.0);
  EXPECT_GT(hi, 0.0);
  cv::minMaxLoc(first.ambient, &lo, &hi);
  EXPECT_LT(lo, hi);
}

// Scenario: the cylinder with its default speckle (0.10) and without (0). The renderer draws the
// speckle only where the stripe can be; the result is the unspeckled layer times the whole
// image's speckle_pattern for the same seed, bit for bit (sim_views.cpp relies on it).
TEST(RenderRegions, LaserSpeckleIsTheWholeImagesPattern) {
  const SimRig rig = default_rig();
  const CameraRays rays(rig.right.camera);
  const CylinderSceneParams params = default_cylinder_scene();
  CylinderSceneParams flat = params;
  flat.laser.speckle_contrast = 0.0;
  const RenderedScene speckled = render_clean(rays, rig.right.sensor, CylinderScene(params), 11);
  const RenderedScene plain = render_clean(rays, rig.right.sensor, CylinderScene(flat), 11);
  const cv::Mat expected =
      plain.laser.mul(speckle_pattern(plain.laser.size(), params.laser.speckle_contrast, 11));
  EXPECT_TRUE(same_bits(speckled.laser, expected));
  EXPECT_TRUE(same_bits(speckled.ambient, plain.ambient));
}

}  // namespace
}  // namespace station::sim
