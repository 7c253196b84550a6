// Labelling (step 3 of GridOptions' method, calib/target_detect.h): the lattice components
// assigned to the target's planes in every orientation and offset, scored by a normalised DLT,
// and the ambiguity test that the best labelling must pass.
#include "calib/target_detect.h"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <functional>
#include <limits>
#include <map>
#include <optional>
#include <set>
#include <sstream>
#include <utility>

#include <Eigen/Geometry>

#include "calib/target_detect_detail.h"
#include "calib/target_file.h"

namespace station::calib {

namespace {

using detail::Component;
using detail::Site;

// One way of mapping a component onto a plane's grid: the lattice orientation (one of the 8
// symmetries of the square lattice) and the offset.
struct PlaneLabelling {
  int component = -1;
  int plane = -1;
  std::vector<int> features;  // features that fall on the grid
  std::vector<int> ids;       // their target point ids
  std::vector<int> rows, columns;
};

// Every labelling of component c on plane p whose sites fit the grid, allowing up to
// `max_extra` spurious lines beyond the grid (dropped) on each axis.
std::vector<PlaneLabelling> plane_labellings(const Component& c, int ci, const Target& target,
                                             int p, int first_id) {
  constexpr int kMaxExtra = 2;
  const TargetPlane& plane = target.planes[p];
  std::vector<PlaneLabelling> out;
  for (int o = 0; o < 8; ++o) {
    std::vector<Site> s(c.sites.size());
    for (size_t k = 0; k < c.sites.size(); ++k) {
      int i = c.sites[k].first, j = c.sites[k].second;
      if (o & 4) std::swap(i, j);
      if (o & 1) i = -i;
      if (o & 2) j = -j;
      s[k] = {i, j};
    }
    int imin = std::numeric_limits<int>::max(), imax = std::numeric_limits<int>::min();
    int jmin = imin, jmax = imax;
    for (const auto& v : s) {
      imin = std::min(imin, v.first);
      imax = std::max(imax, v.first);
      jmin = std::min(jmin, v.second);
      jmax = std::max(jmax, v.second);
    }
    const int er = imax - imin + 1, ec = jmax - jmin + 1;
    if (er > plane.rows + kMaxExtra || ec > plane.columns + kMaxExtra) continue;
    const int r_lo = std::min(0, plane.rows - er), r_hi = std::max(0, plane.rows - er);
    const int c_lo = std::min(0, plane.columns - ec), c_hi = std::max(0, plane.columns - ec);
    for (int ro = r_lo; ro <= r_hi; ++ro) {
      for (int co = c_lo; co <= c_hi; ++co) {
        PlaneLabelling l;
        l.component = ci;
        l.plane = p;
        for (size_t k = 0; k < s.size(); ++k) {
          const int r = s[k].first - imin + ro;
          const int col = s[k].second - jmin + co;
          if (r < 0 || r >= plane.rows || col < 0 || col >= plane.columns) continue;
          l.features.push_back(c.features[k]);
          l.ids.push_back(first_id + r * plane.columns + col);
          l.rows.push_back(r);
          l.columns.push_back(col);
        }
        if (2 * l.features.size() >= c.features.size()) out.push_back(std::move(l));
      }
    }
  }
  return out;
}

struct Hypothesis {
  std::vector<const PlaneLabelling*> parts;
  double rms_px = std::numeric_limits<double>::infinity();  // over the inliers
  ProjectionMatrix P = ProjectionMatrix::Zero();
  std::vector<bool> inlier;  // per point, in collect() order
  int n_points = 0;
};

void collect(const Hypothesis& h, const std::vector<Eigen::Vector2d>& features,
             const Point3List& all, Point3List* world, Point2List* image) {
  world->clear();
  image->clear();
  for (const PlaneLabelling* l : h.parts) {
    for (size_t k = 0; k < l->features.size(); ++k) {
      world->push_back(all[l->ids[k]]);
      image->push_back(features[l->features[k]]);
    }
  }
}

// DLT projection with its sign fixed so that the depths are positive; nullopt when the fit is
// degenerate or needs a mirror-image camera (P = K [R | t] has det M > 0 with positive depths).
std::optional<ProjectionMatrix> proper_dlt(const Point3List& world, const Point2List& image) {
  ProjectionMatrix P;
  try {
    P = estimate_projection_dlt(world, image, DltMethod::kNormalized);
  } catch (const CalibError&) {
    return std::nullopt;
  }
  int positive = 0;
  for (const auto& X : world) positive += (P.row(2).dot(X.homogeneous()) > 0.0) ? 1 : 0;
  if (2 * positive < static_cast<int>(world.size())) P = -P;
  if (!(P.leftCols<3>().determinant() > 0.0)) return std::nullopt;
  for (const auto& X : world) {
    if (!(P.row(2).dot(X.homogeneous()) > 0.0)) return std::nullopt;
  }
  return P;
}

std::vector<double> residuals(const ProjectionMatrix& P, const Point3List& world,
                              const Point2List& image) {
  std::vector<double> r(world.size());
  for (size_t k = 0; k < world.size(); ++k) {
    r[k] = ((P * world[k].homogeneous()).hnormalized() - image[k]).norm();
  }
  return r;
}

// Scores a labelling: DLT, then points past max(outlier_min_px, outlier_factor x median) are
// set aside (a feature that joined the wrong lattice site, or clutter) and the DLT is fitted
// again to the rest. More than a tenth of outliers condemns the labelling itself.
void score(Hypothesis& h, const Point3List& world, const Point2List& image,
           const GridOptions& options) {
  h.rms_px = std::numeric_limits<double>::infinity();
  auto P = proper_dlt(world, image);
  if (!P) return;
  std::vector<double> r = residuals(*P, world, image);
  std::vector<double> sorted = r;
  std::nth_element(sorted.begin(), sorted.begin() + sorted.size() / 2, sorted.end());
  const double limit =
      std::max(options.outlier_min_px, options.outlier_factor * sorted[sorted.size() / 2]);
  h.inlier.assign(world.size(), true);
  Point3List w;
  Point2List i;
  for (size_t k = 0; k < r.size(); ++k) {
    h.inlier[k] = r[k] <= limit;
    if (h.inlier[k]) {
      w.push_back(world[k]);
      i.push_back(image[k]);
    }
  }
  if (10 * (world.size() - w.size()) > world.size()) return;
  if (w.size() < world.size()) {
    P = proper_dlt(w, i);
    if (!P) return;
    r = residuals(*P, w, i);
  }
  double ss = 0.0;
  for (double x : r) ss += x * x;
  h.P = *P;
  h.rms_px = std::sqrt(ss / static_cast<double>(r.size()));
}

std::string percent(double fraction) {
  std::ostringstream os;
  os << static_cast<int>(std::floor(100.0 * fraction + 1e-9)) << "%";
  return os.str();
}

std::string feature_word(TargetFeature f) { return f == TargetFeature::kDots ? "dots" : "corners"; }

}  // namespace

DetectionResult identify_target_points(const std::vector<Eigen::Vector2d>& features_px,
                                       const Target& target, ImageSize image_size,
                                       const GridOptions& options) {
  DetectionResult result;
  result.feature = target.feature;
  result.image_size = image_size;
  result.candidates_px = features_px;
  result.candidate_component.assign(features_px.size(), -1);
  auto& diag = result.diagnostics;
  diag.candidates = static_cast<int>(features_px.size());
  const int n_target = target.point_count();
  const std::string what = "target '" + target.id + "' (" + feature_word(target.feature) + ")";
  // A target that the target file would refuse: its point list alone could exhaust memory.
  if (n_target > kMaxTargetPoints) {
    throw CalibError(what + ": " +
                     (n_target == std::numeric_limits<int>::max() ? std::string("more than 2^31")
                                                                  : std::to_string(n_target)) +
                     " grid points, more than the limit of " + std::to_string(kMaxTargetPoints) +
                     "; check the target's rows and columns");
  }

  auto fail = [&](DetectionFailure f, const std::string& msg) {
    diag.failure = f;
    diag.summary = msg;
    throw TargetDetectionError(f, msg, result, cv::Mat());
  };

  // Components smaller than a tenth of the smallest plane are clutter, not a grid.
  int smallest_plane = std::numeric_limits<int>::max();
  for (const auto& pl : target.planes) {
    // In 64 bits: a target built in code need not respect the target file's limits.
    smallest_plane = static_cast<int>(
        std::min<std::int64_t>(smallest_plane, std::int64_t{pl.rows} * pl.columns));
  }
  const int min_component = std::max(6, smallest_plane / 10);

  std::vector<Component> all = detail::grow_lattice(features_px, options.lattice_tolerance);
  auto by_size = [](const Component& a, const Component& b) {
    return a.features.size() > b.features.size();
  };
  std::sort(all.begin(), all.end(), by_size);
  // Extents for the merge are taken in the grid's basis.
  for (auto& c : all) detail::align_basis(c);
  int short_side = 0, long_side = 0;
  for (const auto& pl : target.planes) {
    short_side = std::max(short_side, std::min(pl.rows, pl.columns));
    long_side = std::max(long_side, std::max(pl.rows, pl.columns));
  }
  detail::merge_components(all, features_px, short_side, long_side);
  std::sort(all.begin(), all.end(), by_size);
  std::vector<Component> comps;
  for (auto& c : all) {
    if (static_cast<int>(c.features.size()) < min_component) continue;
    detail::align_basis(c);
    diag.component_sizes.push_back(static_cast<int>(c.features.size()));
    for (int f : c.features) result.candidate_component[f] = static_cast<int>(comps.size());
    comps.push_back(std::move(c));
  }
  // Clutter can form small lattices; a target shows at least one grid of half a plane.
  const int min_plane_grid = (smallest_plane + 1) / 2;
  if (comps.empty() || static_cast<int>(comps[0].features.size()) < min_plane_grid) {
    std::ostringstream os;
    os << "no " << what << " in the image: " << features_px.size() << " candidate "
       << feature_word(target.feature) << " but no grid of " << min_plane_grid
       << " or more (largest " << (comps.empty() ? 0 : comps[0].features.size())
       << "); check that the target is in view, in focus and lit, and that the target file "
          "describes it";
    fail(DetectionFailure::kNoTarget, os.str());
  }
  const int n_comps = std::min<int>(static_cast<int>(comps.size()), options.max_components);
  int lattice_points = 0;
  for (int c = 0; c < n_comps; ++c) lattice_points += static_cast<int>(comps[c].features.size());

  // Plane offsets in the id numbering (Target::points order).
  std::vector<int> first_id;
  int id0 = 0;
  for (const auto& pl : target.planes) {
    first_id.push_back(id0);
    id0 += pl.rows * pl.columns;
  }
  std::vector<std::vector<std::vector<PlaneLabelling>>> options_cp(n_comps);
  for (int c = 0; c < n_comps; ++c) {
    for (int p = 0; p < static_cast<int>(target.planes.size()); ++p) {
      options_cp[c].push_back(plane_labellings(comps[c], c, target, p, first_id[p]));
    }
  }

  // Every assignment of components to distinct planes covering at least two planes, every
  // labelling of each, scored by the DLT. Hypotheses below the coverage bound cannot be
  // accepted and are not scored.
  const int min_points = static_cast<int>(std::ceil(options.min_coverage * n_target - 1e-9));
  const Point3List world_all = target.points();
  std::vector<Hypothesis> scored;
  int best_count = 0;
  const int n_planes = static_cast<int>(target.planes.size());
  std::vector<int> assign(n_comps, -1);  // plane per component, -1 unused
  Point3List W;
  Point2List I;
  std::function<void(int)> assign_rec;
  std::function<void(const std::vector<int>&, size_t, Hypothesis&)> label_rec;
  label_rec = [&](const std::vector<int>& used, size_t k, Hypothesis& h) {
    if (k == used.size()) {
      int count = 0;
      for (const auto* l : h.parts) count += static_cast<int>(l->features.size());
      best_count = std::max(best_count, count);
      if (count < min_points) return;
      collect(h, features_px, world_all, &W, &I);
      ++diag.labellings_tried;
      Hypothesis s = h;
      s.n_points = count;
      score(s, W, I, options);
      if (std::isfinite(s.rms_px)) scored.push_back(std::move(s));
      return;
    }
    const int c = used[k];
    for (const auto& l : options_cp[c][assign[c]]) {
      h.parts.push_back(&l);
      label_rec(used, k + 1, h);
      h.parts.pop_back();
    }
  };
  assign_rec = [&](int c) {
    if (c == n_comps) {
      std::vector<int> used;
      std::set<int> planes;
      for (int k = 0; k < n_comps; ++k) {
        if (assign[k] >= 0) {
          used.push_back(k);
          planes.insert(assign[k]);
        }
      }
      if (planes.size() < 2) return;
      Hypothesis h;
      label_rec(used, 0, h);
      return;
    }
    assign_rec(c + 1);  // component c unused
    for (int p = 0; p < n_planes; ++p) {
      if (std::find(assign.begin(), assign.end(), p) != assign.end()) continue;
      assign[c] = p;
      assign_rec(c + 1);
      assign[c] = -1;
    }
  };
  assign_rec(0);

  if (scored.empty()) {
    std::ostringstream os;
    if (comps.size() < 2 || n_planes < 2) {
      os << what << " only partly visible: one grid of " << comps[0].features.size()
         << " points found, but the target has " << n_planes
         << " planes and a calibration needs points on two; bring both planes into view";
    } else {
      const int shown = std::max(best_count, 0);
      os << what << " only partly visible: at most " << shown << " of " << n_target
         << " points identified (" << percent(static_cast<double>(shown) / n_target)
         << "), at least " << percent(options.min_coverage) << " are needed (" << lattice_points
         << " points in the grids found); bring the whole target into view or remove what hides "
            "it";
    }
    fail(DetectionFailure::kIncomplete, os.str());
  }
  std::sort(scored.begin(), scored.end(),
            [](const Hypothesis& a, const Hypothesis& b) { return a.rms_px < b.rms_px; });

  // Ambiguity: the best labelling must be clearly better than every labelling that gives some
  // feature another id (labellings that differ only in points they both reject are one
  // labelling). A lens the DLT cannot model raises every RMS alike, so close rivals are
  // compared again after a fit with two radial terms.
  auto ambiguous = [&](double best, double second) {
    return second < options.ambiguity_ratio * best;
  };
  auto conflict = [&](const Hypothesis& x, const Hypothesis& y) {
    std::map<int, int> ids;  // feature -> id of x's inliers
    size_t k = 0;
    for (const PlaneLabelling* l : x.parts) {
      for (size_t m = 0; m < l->features.size(); ++m, ++k) {
        if (x.inlier[k]) ids[l->features[m]] = l->ids[m];
      }
    }
    k = 0;
    for (const PlaneLabelling* l : y.parts) {
      for (size_t m = 0; m < l->features.size(); ++m, ++k) {
        if (!y.inlier[k]) continue;
        const auto it = ids.find(l->features[m]);
        if (it != ids.end() && it->second != l->ids[m]) return true;
      }
    }
    return false;
  };
  auto first_rival = [&](const std::vector<size_t>& among, size_t of) -> std::optional<size_t> {
    for (size_t k : among) {
      if (k != of && conflict(scored[of], scored[k])) return k;
    }
    return std::nullopt;
  };
  std::vector<size_t> all_indices(scored.size());
  for (size_t k = 0; k < scored.size(); ++k) all_indices[k] = k;
  size_t best_index = 0;
  const auto rival = first_rival(all_indices, 0);
  diag.best_rms_px = scored[0].rms_px;
  diag.runner_up_rms_px = rival ? scored[*rival].rms_px : 0.0;
  if (rival && ambiguous(scored[0].rms_px, scored[*rival].rms_px)) {
    diag.refined_comparison = true;
    RefineOptions ro;
    ro.model = DistortionModel::kBrown;
    ro.terms = {"k1", "k2"};
    ro.max_iterations = 50;
    // The best and its closest rivals, refined.
    std::vector<size_t> close = {0};
    for (size_t k = 1; k < scored.size() && close.size() < 4; ++k) {
      if (!ambiguous(scored[0].rms_px, scored[k].rms_px)) break;
      if (conflict(scored[0], scored[k])) close.push_back(k);
    }
    std::vector<double> refined_rms(scored.size(), std::numeric_limits<double>::infinity());
    for (size_t k : close) {
      collect(scored[k], features_px, world_all, &W, &I);
      Point3List wi;
      Point2List ii;
      for (size_t m = 0; m < W.size(); ++m) {
        if (!scored[k].inlier[m]) continue;
        wi.push_back(W[m]);
        ii.push_back(I[m]);
      }
      try {
        refined_rms[k] = calibrate_camera(wi, ii, image_size, ro, "detection").rms_px;
      } catch (const CalibError&) {
      }
    }
    std::sort(close.begin(), close.end(),
              [&](size_t x, size_t y) { return refined_rms[x] < refined_rms[y]; });
    best_index = close[0];
    const auto refined_rival = first_rival(close, best_index);
    diag.best_rms_px = refined_rms[best_index];
    diag.runner_up_rms_px = refined_rival ? refined_rms[*refined_rival] : 0.0;
    if (refined_rival && ambiguous(refined_rms[best_index], refined_rms[*refined_rival])) {
      std::ostringstream os;
      os.precision(3);
      os << what << " is ambiguous: two labellings of the grids explain the image alike (RMS "
         << refined_rms[best_index] << " px and " << refined_rms[*refined_rival]
         << " px after a fit with lens distortion); the target is symmetric, or too many border "
            "points are hidden to tell its planes and their orientation apart; show the whole "
            "target, or use a target whose planes differ";
      fail(DetectionFailure::kAmbiguous, os.str());
    }
  }
  const Hypothesis& best = scored[best_index];

  // The best labelling's outliers are left out.
  size_t k = 0;
  for (const PlaneLabelling* l : best.parts) {
    for (size_t m = 0; m < l->features.size(); ++m, ++k) {
      if (!best.inlier[k]) {
        ++diag.outliers_dropped;
        continue;
      }
      DetectedPoint p;
      p.id = l->ids[m];
      p.measured_px = features_px[l->features[m]];
      p.image_px = p.measured_px;
      p.plane = l->plane;
      p.row = l->rows[m];
      p.column = l->columns[m];
      result.points.push_back(p);
    }
  }
  std::sort(result.points.begin(), result.points.end(),
            [](const DetectedPoint& a, const DetectedPoint& b) { return a.id < b.id; });
  diag.coverage = static_cast<double>(result.points.size()) / n_target;
  std::set<int> planes_seen;
  for (const auto& p : result.points) planes_seen.insert(p.plane);
  {
    std::ostringstream os;
    os.precision(3);
    os << feature_word(target.feature) << ": " << result.points.size() << " of " << n_target
       << " points (" << percent(diag.coverage) << ") on " << planes_seen.size() << " planes, "
       << diag.candidates << " candidates, " << (diag.refined_comparison ? "fit" : "DLT") << " RMS "
       << diag.best_rms_px << " px (runner-up " << diag.runner_up_rms_px << " px)";
    if (diag.outliers_dropped > 0) os << ", " << diag.outliers_dropped << " outliers dropped";
    diag.summary = os.str();
  }
  if (static_cast<int>(result.points.size()) < min_points) {
    std::ostringstream os;
    os << what << " only partly visible: " << result.points.size() << " of " << n_target
       << " points identified (" << percent(diag.coverage) << "), at least "
       << percent(options.min_coverage)
       << " are needed; bring the whole target into view or "
          "remove what hides it";
    fail(DetectionFailure::kIncomplete, os.str());
  }
  return result;
}

}  // namespace station::calib
