// A sim camera's views: rendering a scene once without speckle, the speckle pool made from it,
// and the cache of both.
#include "sim/sim_views.h"

#include <cstdio>

#include "sim/camera_rays.h"
#include "sim/error.h"
#include "sim/rig_file.h"
#include "sim/scene_cylinder.h"
#include "sim/scene_target.h"
#include "sim/seed.h"

namespace station::sim {
namespace {

// What the geometry of a view depends on: the rig, the scene and its shape, the camera.
std::string geometry_key(const SimSceneSpec& spec, const std::string& camera) {
  std::string key = spec.rig_path + "|" + camera + "|";
  if (spec.scene == SceneKind::kTarget) {
    return key + "target|" + std::to_string(static_cast<int>(spec.target));
  }
  char numbers[80];
  std::snprintf(numbers, sizeof numbers, "%.17g|%.17g", spec.diameter_mm, spec.laser_tilt_deg);
  return key + "cylinder|" + numbers;
}

// What a pool depends on besides its geometry: the speckle (the target has none).
std::string pool_key(const SimSceneSpec& spec, const std::string& camera) {
  if (spec.scene == SceneKind::kTarget) return geometry_key(spec, camera);
  char numbers[80];
  std::snprintf(numbers, sizeof numbers, "|%.17g|%llu|%d", spec.speckle_contrast.value_or(-1.0),
                static_cast<unsigned long long>(spec.seed), spec.speckle_pool);
  return geometry_key(spec, camera) + numbers;
}

CylinderSceneParams cylinder_params(const SimSceneSpec& spec) {
  CylinderSceneParams params = default_cylinder_scene(spec.diameter_mm, spec.laser_tilt_deg);
  if (spec.speckle_contrast) params.laser.speckle_contrast = *spec.speckle_contrast;
  return params;
}

}  // namespace

std::string scene_name(SceneKind scene) {
  return scene == SceneKind::kTarget ? "target" : "cylinder";
}

std::shared_ptr<const RenderedScene> render_unspeckled(const SimSceneSpec& spec,
                                                       const std::string& camera) {
  if (camera != "left" && camera != "right") {
    throw SimError("sim camera '" + camera + "': the rig has the cameras 'left' and 'right'");
  }
  const SimRig rig = spec.rig_path.empty() ? default_rig() : load_rig(spec.rig_path);
  const SimCamera& rig_camera = camera == "left" ? rig.left : rig.right;
  std::unique_ptr<Scene> scene;
  if (spec.scene == SceneKind::kTarget) {
    scene = std::make_unique<TargetScene>(calib::paper_target(spec.target));
  } else {
    // The speckle only multiplies the finished laser layer (render_clean), so the layer without
    // it is the same whatever the contrast, and speckle_views adds it.
    CylinderSceneParams params = cylinder_params(spec);
    params.laser.speckle_contrast = 0.0;
    scene = std::make_unique<CylinderScene>(params);
  }
  const CameraRays rays(rig_camera.camera);
  return std::make_shared<const RenderedScene>(render_clean(rays, rig_camera.sensor, *scene, 0));
}

std::shared_ptr<const ViewPool> speckle_views(const RenderedScene& unspeckled,
                                              const SimSceneSpec& spec, const std::string& camera) {
  if (spec.speckle_pool < 1 || spec.speckle_pool > kMaxSpecklePool) {
    throw SimError("sim camera '" + camera + "': a speckle pool of " +
                   std::to_string(spec.speckle_pool) + " views; use 1 to " +
                   std::to_string(kMaxSpecklePool));
  }
  auto pool = std::make_shared<ViewPool>();
  const double contrast =
      spec.scene == SceneKind::kCylinder ? cylinder_params(spec).laser.speckle_contrast : 0.0;
  if (unspeckled.laser.empty() || !(contrast > 0.0)) {
    pool->views.push_back(unspeckled);  // Nothing differs between views of it.
    return pool;
  }
  for (int k = 0; k < spec.speckle_pool; ++k) {
    // Seeded like station-sim render's for view 0, so that a sim camera shows what its PNG files
    // show; each further view is the part moved on, with speckle of its own.
    const std::string purpose = "speckle/" + camera + (k == 0 ? "" : "/" + std::to_string(k));
    RenderedScene view = unspeckled;  // Shares the ambient layer.
    // A new buffer: assigning the product to a header that shares unspeckled's laser layer would
    // write into it.
    view.laser = cv::Mat();
    view.laser = unspeckled.laser.mul(
        speckle_pattern(unspeckled.laser.size(), contrast, derive_seed(spec.seed, purpose)));
    pool->views.push_back(std::move(view));
  }
  return pool;
}

std::shared_ptr<const ViewPool> render_pool(const SimSceneSpec& spec, const std::string& camera) {
  return speckle_views(*render_unspeckled(spec, camera), spec, camera);
}

std::shared_ptr<const RenderedScene> render_view(const SimSceneSpec& spec,
                                                 const std::string& camera) {
  SimSceneSpec one = spec;
  one.speckle_pool = 1;
  return std::make_shared<const RenderedScene>(render_pool(one, camera)->views.front());
}

template <typename T>
std::shared_ptr<const T> ViewCache::find(Entries<T>& entries, const std::string& key) {
  for (auto it = entries.begin(); it != entries.end(); ++it) {
    if (it->first == key) {
      entries.splice(entries.begin(), entries, it);
      return entries.front().second;
    }
  }
  return nullptr;
}

template <typename T>
void ViewCache::keep(Entries<T>& entries, const std::string& key, std::shared_ptr<const T> value) {
  for (auto it = entries.begin(); it != entries.end(); ++it) {
    if (it->first == key) {
      entries.erase(it);
      break;
    }
  }
  entries.emplace_front(key, std::move(value));
  while (entries.size() > capacity_) entries.pop_back();
}

std::shared_ptr<const ViewPool> ViewCache::get(const SimSceneSpec& spec,
                                               const std::string& camera) {
  const std::string key = pool_key(spec, camera);
  const std::string geometry = geometry_key(spec, camera);
  std::shared_ptr<const RenderedScene> unspeckled;
  {
    std::lock_guard lock(mutex_);
    if (auto pool = find(pools_, key)) return pool;
    unspeckled = find(unspeckled_, geometry);
  }
  // Rendered outside the lock: two cameras of a rig render in parallel. Two requests for the
  // same view at once both render it, which costs time but gives equal results.
  if (!unspeckled) {
    unspeckled = render_unspeckled(spec, camera);
    std::lock_guard lock(mutex_);
    keep(unspeckled_, geometry, unspeckled);
  }
  auto pool = speckle_views(*unspeckled, spec, camera);
  std::lock_guard lock(mutex_);
  keep(pools_, key, pool);
  return pool;
}

std::uint64_t frame_seed(std::uint64_t seed, const std::string& camera, std::uint64_t n) {
  return derive_seed(seed, "frame/" + camera + "/" + std::to_string(n));
}

}  // namespace station::sim
