// What a sim camera shows: the scene spec, its rendered views (a speckle pool sharing one ambient
// layer) and the cache that keeps them between openings of a camera.
#pragma once

#include <cstddef>
#include <cstdint>
#include <list>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "calib/target.h"
#include "sim/render.h"
#include "sim/render_command.h"

namespace station::sim {

// What a simulated camera looks at: the rig and the scene, as station-sim render takes them.
struct SimSceneSpec {
  std::string rig_path;  // Empty: default_rig().
  SceneKind scene = SceneKind::kCylinder;
  calib::TargetFeature target = calib::TargetFeature::kDots;  // Target scene.
  double diameter_mm = 101.417;                               // Cylinder scene.
  double laser_tilt_deg = 0.0;                                // Cylinder scene.
  std::optional<double> speckle_contrast;                     // Cylinder; default: the scene's.
  std::uint64_t seed = 1;  // Speckle (scene) and per-frame noise streams derive from it.
  // Cylinder: views of the part with independent speckle (1 to kMaxSpecklePool), which the
  // laser-on exposures cycle through as if the part moved between them; 1 is a static part.
  int speckle_pool = 1;
};

inline constexpr int kMaxSpecklePool = 64;

// One camera's views of a scene: what its k-th laser-on exposure shows is view(k). All views
// share one ambient layer (the same pixels, not copies) and differ in their laser layer's speckle.
struct ViewPool {
  std::vector<RenderedScene> views;  // views[0] is render_view's; at least one.

  const RenderedScene& view(std::uint64_t k) const { return views[k % views.size()]; }
};

// One camera's clean view of the scene (render_clean): the expensive part, a few hundred ms, done
// once per camera and scene. `camera` is "left" or "right". The speckle is seeded as station-sim
// render seeds it, so the same spec gives the same clean layers as its PNG files. Throws SimError
// for a bad rig file or camera name, with the file and the fix.
// spec.speckle_pool is ignored: this is view 0 of render_pool.
std::shared_ptr<const RenderedScene> render_view(const SimSceneSpec& spec,
                                                 const std::string& camera);

// The scene as render_view renders it but without speckle (render_clean of the scene with its
// speckle contrast set to 0): what speckle_views multiplies. Throws as render_view.
std::shared_ptr<const RenderedScene> render_unspeckled(const SimSceneSpec& spec,
                                                       const std::string& camera);

// The pool of spec.speckle_pool views made from `unspeckled` (render_unspeckled of the same spec
// and camera) by multiplying its laser layer with speckle_pattern, seeded
// derive_seed(spec.seed, "speckle/" + camera) for view 0, as render_view seeds it, and
// derive_seed(spec.seed, "speckle/" + camera + "/" + k) for view k >= 1. The geometry is traced
// once for all views; each more costs one speckle pattern (tens of ms) and 4 bytes a pixel. A
// scene without laser or speckle has one view. Throws SimError for a pool size out of range.
std::shared_ptr<const ViewPool> speckle_views(const RenderedScene& unspeckled,
                                              const SimSceneSpec& spec, const std::string& camera);

// render_unspeckled, then speckle_views.
std::shared_ptr<const ViewPool> render_pool(const SimSceneSpec& spec, const std::string& camera);

// Pools already rendered, so that reopening a camera costs an exposure, not a render. A pool is
// keyed by everything that changes it (rig, scene and its parameters, seed, pool size); a pool
// not cached is made from a cached unspeckled render of the same geometry when there is one,
// which costs its speckle patterns instead of a render. Thread-safe; keeps the `capacity` most
// recently used pools and as many unspeckled renders (at 1280 x 1024: 5 MB for the ambient layer
// that a render and its pools share, and 5 MB for each laser layer).
class ViewCache {
 public:
  explicit ViewCache(std::size_t capacity = 4) : capacity_(capacity) {}
  std::shared_ptr<const ViewPool> get(const SimSceneSpec& spec, const std::string& camera);

 private:
  template <typename T>
  using Entries = std::list<std::pair<std::string, std::shared_ptr<const T>>>;  // MRU first.
  template <typename T>
  std::shared_ptr<const T> find(Entries<T>& entries, const std::string& key);
  template <typename T>
  void keep(Entries<T>& entries, const std::string& key, std::shared_ptr<const T> value);

  std::mutex mutex_;
  std::size_t capacity_;
  Entries<ViewPool> pools_;
  Entries<RenderedScene> unspeckled_;
};

// The seed of the n-th exposure (from 1) of `camera` in a run seeded with `seed`: every frame has
// fresh noise, and the same seed gives the same sequence of frames.
std::uint64_t frame_seed(std::uint64_t seed, const std::string& camera, std::uint64_t n);

// The scene's name in messages and camera info: "target" or "cylinder".
std::string scene_name(SceneKind scene);

}  // namespace station::sim
