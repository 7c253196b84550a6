// Target detection: lattice growing, DLT-scored labelling, overlays, calibration from images.
#include "calib/target_detect.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <functional>
#include <limits>
#include <map>
#include <optional>
#include <set>
#include <sstream>
#include <utility>

#include <Eigen/Dense>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "calib/image_file.h"
#include "calib/perspective_bias.h"
#include "calib/target_file.h"

namespace station::calib {

std::string_view to_string(DetectionFailure failure) {
  switch (failure) {
    case DetectionFailure::kNone:
      return "none";
    case DetectionFailure::kEmptyImage:
      return "empty image";
    case DetectionFailure::kNoTarget:
      return "no target";
    case DetectionFailure::kIncomplete:
      return "incomplete target";
    case DetectionFailure::kAmbiguous:
      return "ambiguous target";
  }
  return "unknown";
}

const DetectedPoint* DetectionResult::find(int id) const {
  const auto it = std::lower_bound(points.begin(), points.end(), id,
                                   [](const DetectedPoint& p, int i) { return p.id < i; });
  return it != points.end() && it->id == id ? &*it : nullptr;
}

Point3List DetectionResult::world(const Target& target) const {
  const Point3List all = target.points();
  Point3List out;
  out.reserve(points.size());
  for (const auto& p : points) out.push_back(all.at(p.id));
  return out;
}

Point2List DetectionResult::image() const {
  Point2List out;
  out.reserve(points.size());
  for (const auto& p : points) out.push_back(p.image_px);
  return out;
}

TargetDetectionError::TargetDetectionError(DetectionFailure failure, const std::string& message,
                                           DetectionResult partial, cv::Mat overlay)
    : CalibError(message),
      failure_(failure),
      partial_(std::move(partial)),
      overlay_(std::move(overlay)) {}

namespace {

// ---------------------------------------------------------------------------------------------
// Lattice growing.

using Site = std::pair<int, int>;  // lattice coordinates (i, j) of a feature in its component

struct Component {
  std::vector<int> features;  // indices into the feature list
  std::vector<Site> sites;    // the same order
};

double cross2(const Eigen::Vector2d& a, const Eigen::Vector2d& b) {
  return a.x() * b.y() - a.y() * b.x();
}

// Similarity normalising 2D points (Hartley): centroid to the origin, mean distance sqrt(2).
Eigen::Matrix3d normalizing_transform(const std::vector<Eigen::Vector2d>& pts) {
  Eigen::Vector2d mean = Eigen::Vector2d::Zero();
  for (const auto& p : pts) mean += p;
  mean /= static_cast<double>(pts.size());
  double d = 0.0;
  for (const auto& p : pts) d += (p - mean).norm();
  d /= static_cast<double>(pts.size());
  const double s = d > 0.0 ? std::sqrt(2.0) / d : 1.0;
  Eigen::Matrix3d T;
  T << s, 0, -s * mean.x(), 0, s, -s * mean.y(), 0, 0, 1;
  return T;
}

// Plane-to-image homography from lattice coordinates by the normalised DLT (Hartley & Zisserman,
// Multiple View Geometry, 2nd ed., alg. 4.2).
std::optional<Eigen::Matrix3d> fit_homography(const std::vector<Eigen::Vector2d>& from,
                                              const std::vector<Eigen::Vector2d>& to) {
  const Eigen::Matrix3d Tf = normalizing_transform(from);
  const Eigen::Matrix3d Tt = normalizing_transform(to);
  const auto n = static_cast<Eigen::Index>(from.size());
  Eigen::MatrixXd A(2 * n, 9);
  for (Eigen::Index k = 0; k < n; ++k) {
    const Eigen::Vector3d x = Tf * from[k].homogeneous();
    const Eigen::Vector3d y = Tt * to[k].homogeneous();
    A.row(2 * k) << 0, 0, 0, -y.z() * x.transpose(), y.y() * x.transpose();
    A.row(2 * k + 1) << y.z() * x.transpose(), 0, 0, 0, -y.x() * x.transpose();
  }
  const Eigen::JacobiSVD<Eigen::MatrixXd> svd(A, Eigen::ComputeFullV);
  const Eigen::VectorXd h = svd.matrixV().col(8);
  Eigen::Matrix3d Hn;
  Hn << h(0), h(1), h(2), h(3), h(4), h(5), h(6), h(7), h(8);
  const Eigen::Matrix3d H = Tt.inverse() * Hn * Tf;
  if (!H.allFinite() || std::abs(H(2, 2)) < 1e-300) return std::nullopt;
  return H / H(2, 2);
}

// Seeds are found before any homography is known, from the affine cross p +- a, p +- b, which
// perspective bends by several percent of a step: their tests are looser than the growth's.
constexpr double kPairAsymmetry = 0.3;   // |d1 + d2| / |(d1 - d2) / 2| of an opposite pair
constexpr double kSeedTolerance = 0.25;  // of a step, for the seed's 3 x 3 neighbourhood

class LatticeGrower {
 public:
  LatticeGrower(const std::vector<Eigen::Vector2d>& pts, double tolerance)
      : pts_(pts), tolerance_(tolerance), owner_(pts.size(), -1) {}

  // Grows components until no seed is left. Each component is the largest of those grown from
  // the best few free seeds, so that one unlucky seed (a neighbourhood that happens to look
  // regular across the fold) cannot claim a plane's features for a skewed lattice.
  std::vector<Component> grow_all() {
    constexpr int kTrials = 6;
    const std::vector<Seed> seeds = find_seeds();
    std::vector<Component> out;
    for (;;) {
      const std::vector<int> committed = owner_;
      Component best;
      std::vector<int> best_owner;
      int trials = 0;
      for (const Seed& s : seeds) {
        if (trials == kTrials) break;
        if (owner_[s.centre] >= 0 || owner_[s.a_plus] >= 0 || owner_[s.a_minus] >= 0 ||
            owner_[s.b_plus] >= 0 || owner_[s.b_minus] >= 0) {
          continue;
        }
        ++trials;
        Component c = grow(s, static_cast<int>(out.size()));
        if (c.features.size() > best.features.size()) {
          best = std::move(c);
          best_owner = owner_;
        }
        owner_ = committed;
      }
      if (trials == 0) break;
      owner_ = best_owner;
      out.push_back(std::move(best));
    }
    return out;
  }

 private:
  struct Seed {
    int centre, a_plus, a_minus, b_plus, b_minus;
    int support;       // of the 8 neighbours p +- a, p +- b, p +- a +- b, how many are features
    double asymmetry;  // homography residual of the neighbourhood, in lattice steps
  };

  int nearest(const Eigen::Vector2d& q, double max_dist, bool free_only) const {
    int best = -1;
    double best_d = max_dist;
    for (size_t k = 0; k < pts_.size(); ++k) {
      if (free_only && owner_[k] >= 0) continue;
      const double d = (pts_[k] - q).norm();
      if (d < best_d) {
        best_d = d;
        best = static_cast<int>(k);
      }
    }
    return best;
  }

  // A seed is a feature with two pairs of opposite neighbours along non-parallel directions: the
  // shortest such pair and the shortest one at least 30 degrees away from it.
  std::vector<Seed> find_seeds() const {
    constexpr int kNeighbours = 12;
    std::vector<Seed> seeds;
    for (size_t p = 0; p < pts_.size(); ++p) {
      std::vector<std::pair<double, int>> nn;
      for (size_t k = 0; k < pts_.size(); ++k) {
        if (k != p) nn.emplace_back((pts_[k] - pts_[p]).squaredNorm(), static_cast<int>(k));
      }
      const size_t m = std::min<size_t>(kNeighbours, nn.size());
      std::partial_sort(nn.begin(), nn.begin() + m, nn.end());
      struct Pair {
        int plus, minus;
        Eigen::Vector2d v;
        double asym;
      };
      std::vector<Pair> pairs;
      for (size_t i = 0; i < m; ++i) {
        for (size_t j = i + 1; j < m; ++j) {
          const Eigen::Vector2d di = pts_[nn[i].second] - pts_[p];
          const Eigen::Vector2d dj = pts_[nn[j].second] - pts_[p];
          const Eigen::Vector2d v = 0.5 * (di - dj);
          const double asym = (di + dj).norm() / v.norm();
          if (asym < kPairAsymmetry) pairs.push_back({nn[i].second, nn[j].second, v, asym});
        }
      }
      if (pairs.size() < 2) continue;
      std::sort(pairs.begin(), pairs.end(),
                [](const Pair& x, const Pair& y) { return x.v.norm() < y.v.norm(); });
      const Pair& a = pairs[0];
      const Pair* b = nullptr;
      for (size_t k = 1; k < pairs.size(); ++k) {
        if (std::abs(cross2(a.v, pairs[k].v)) > 0.5 * a.v.norm() * pairs[k].v.norm()) {
          b = &pairs[k];
          break;
        }
      }
      if (b == nullptr) continue;
      // The steps must span the lattice, not a sublattice: a feature half-way along a step
      // means the pair skipped a lattice line (or straddles the fold between the planes), and
      // one at the centre of a cell means the steps are diagonals (when a neighbour is missing).
      const double half_tol = kSeedTolerance * 0.5 * std::min(a.v.norm(), b->v.norm());
      bool primitive = true;
      const std::array<Eigen::Vector2d, 4> steps = {a.v, b->v, a.v + b->v, a.v - b->v};
      for (const Eigen::Vector2d& h : steps) {
        primitive = primitive && nearest(pts_[p] + 0.5 * h, half_tol, false) < 0 &&
                    nearest(pts_[p] - 0.5 * h, half_tol, false) < 0;
      }
      if (!primitive) continue;
      Seed s{static_cast<int>(p), a.plus, a.minus, b->plus, b->minus, 0, 0.0};
      // Support: how many of the 3 x 3 neighbourhood's sites hold a feature. Regularity: the RMS
      // residual of a homography fitted to them, in lattice steps; a pair that straddles the
      // fold between the planes may look symmetric, but bends the lattice lines through p.
      const double step = std::min(a.v.norm(), b->v.norm());
      const double tol = kSeedTolerance * step;
      std::vector<Eigen::Vector2d> from, to;
      for (int si = -1; si <= 1; ++si) {
        for (int sj = -1; sj <= 1; ++sj) {
          const int f = nearest(pts_[p] + si * a.v + sj * b->v, tol, false);
          if (f < 0) continue;
          if (si != 0 || sj != 0) ++s.support;
          from.emplace_back(si, sj);
          to.push_back(pts_[f]);
        }
      }
      if (s.support < 6) continue;
      const auto H = fit_homography(from, to);
      if (!H) continue;
      double ss = 0.0;
      for (size_t k = 0; k < from.size(); ++k) {
        ss += ((*H * from[k].homogeneous()).hnormalized() - to[k]).squaredNorm();
      }
      s.asymmetry = std::sqrt(ss / from.size()) / step;
      seeds.push_back(s);
    }
    std::sort(seeds.begin(), seeds.end(), [](const Seed& x, const Seed& y) {
      return x.support != y.support ? x.support > y.support : x.asymmetry < y.asymmetry;
    });
    return seeds;
  }

  // The image position of lattice site q from the labelled sites around it: a homography if they
  // span two lattice directions with at least five points, else an affine map. Also returns the
  // local lattice spacing (the shorter image step at q).
  std::optional<std::pair<Eigen::Vector2d, double>> predict(const std::map<Site, int>& sites,
                                                            Site q) const {
    for (int radius = 2; radius <= 3; ++radius) {
      std::vector<Eigen::Vector2d> from, to;
      std::set<int> is, js;
      for (int di = -radius; di <= radius; ++di) {
        for (int dj = -radius; dj <= radius; ++dj) {
          const auto it = sites.find({q.first + di, q.second + dj});
          if (it == sites.end()) continue;
          from.emplace_back(q.first + di, q.second + dj);
          to.push_back(pts_[it->second]);
          is.insert(q.first + di);
          js.insert(q.second + dj);
        }
      }
      if (from.size() < 3 || is.size() < 2 || js.size() < 2) continue;
      const Eigen::Vector2d qi(q.first, q.second);
      std::optional<Eigen::Matrix3d> H;
      Eigen::Matrix<double, 2, 3> Aff;
      bool use_h = false;
      if (from.size() >= 5) {
        H = fit_homography(from, to);
        use_h = H.has_value();
      }
      if (!use_h) {
        // Affine least squares [i j 1] -> (x, y); needs three non-collinear sites.
        Eigen::MatrixXd M(from.size(), 3);
        Eigen::MatrixXd Y(from.size(), 2);
        for (size_t k = 0; k < from.size(); ++k) {
          M.row(k) << from[k].x(), from[k].y(), 1.0;
          Y.row(k) = to[k].transpose();
        }
        const Eigen::ColPivHouseholderQR<Eigen::MatrixXd> qr(M);
        if (qr.rank() < 3) continue;
        Aff = qr.solve(Y).transpose();
      }
      auto at = [&](const Eigen::Vector2d& s) -> Eigen::Vector2d {
        if (use_h) return (*H * s.homogeneous()).hnormalized();
        return Aff * s.homogeneous();
      };
      const Eigen::Vector2d p = at(qi);
      const double spacing = std::min((at(qi + Eigen::Vector2d(1, 0)) - p).norm(),
                                      (at(qi + Eigen::Vector2d(0, 1)) - p).norm());
      if (!p.allFinite() || !(spacing > 0.0) || !std::isfinite(spacing)) continue;
      return std::make_pair(p, spacing);
    }
    return std::nullopt;
  }

  Component grow(const Seed& s, int id) {
    std::map<Site, int> sites;
    auto take = [&](Site site, int feature) {
      sites[site] = feature;
      owner_[feature] = id;
    };
    take({0, 0}, s.centre);
    take({1, 0}, s.a_plus);
    take({-1, 0}, s.a_minus);
    take({0, 1}, s.b_plus);
    take({0, -1}, s.b_minus);
    // Sweeps over the empty sites next to the grid, best supported first, until none is added;
    // a site that fails now may succeed later with more labelled neighbours around it.
    for (bool added = true; added;) {
      added = false;
      std::map<Site, int> frontier;  // site -> labelled 8-neighbours
      for (const auto& [site, f] : sites) {
        for (int di = -1; di <= 1; ++di) {
          for (int dj = -1; dj <= 1; ++dj) {
            const Site q{site.first + di, site.second + dj};
            if (!sites.count(q)) ++frontier[q];
          }
        }
      }
      std::vector<std::pair<int, Site>> order;
      for (const auto& [q, n] : frontier) order.emplace_back(-n, q);
      std::sort(order.begin(), order.end());
      for (const auto& [neg_n, q] : order) {
        // A site seen from a single labelled neighbour is a diagonal step off the grid's corner
        // or across the fold: extrapolated from one side only, it is where stray features join.
        if (-neg_n < 2) continue;
        if (sites.count(q)) continue;
        const auto pred = predict(sites, q);
        if (!pred) continue;
        const int f = nearest(pred->first, tolerance_ * pred->second, true);
        if (f < 0) continue;
        take(q, f);
        added = true;
      }
    }
    Component c;
    for (const auto& [site, f] : sites) {
      c.sites.push_back(site);
      c.features.push_back(f);
    }
    return c;
  }

  const std::vector<Eigen::Vector2d>& pts_;
  double tolerance_;
  std::vector<int> owner_;
};

// Joins components that are pieces of one plane's grid, cut apart by a row of missing or hidden
// features that the growth cannot step over: a homography fitted to the larger piece maps every
// feature of the smaller one close to a free site of its lattice. A piece of the other plane
// does not fit, since the fold bends the lattice. Lone features that the growth left out (a
// corner cut off by missing neighbours) join the same way, on sites that keep the piece within
// the largest grid of the target (short_side x long_side).
void merge_components(std::vector<Component>& comps, const std::vector<Eigen::Vector2d>& pts,
                      int short_side, int long_side) {
  constexpr double kSiteTolerance = 0.15;  // lattice steps, for a piece's features
  constexpr double kLoneTolerance = 0.1;   // for a lone feature, which may be clutter
  std::vector<int> owner(pts.size(), -1);
  for (size_t c = 0; c < comps.size(); ++c) {
    for (int f : comps[c].features) owner[f] = static_cast<int>(c);
  }
  for (size_t a = 0; a < comps.size(); ++a) {
    for (bool changed = true; changed;) {
      changed = false;
      Component& A = comps[a];
      if (A.features.size() < 6) break;
      std::vector<Eigen::Vector2d> from, to;
      for (size_t k = 0; k < A.sites.size(); ++k) {
        from.emplace_back(A.sites[k].first, A.sites[k].second);
        to.push_back(pts[A.features[k]]);
      }
      const auto H = fit_homography(from, to);
      if (!H) break;
      const Eigen::Matrix3d Hinv = H->inverse();
      auto lattice = [&](const Eigen::Vector2d& x) -> Eigen::Vector2d {
        return (Hinv * x.homogeneous()).hnormalized();
      };
      auto nearest_site = [](const Eigen::Vector2d& l) {
        return Site{static_cast<int>(std::lround(l.x())), static_cast<int>(std::lround(l.y()))};
      };
      auto off_site = [](const Eigen::Vector2d& l, const Site& s) {
        return (l - Eigen::Vector2d(s.first, s.second)).lpNorm<Eigen::Infinity>();
      };
      // The piece's own fit must be good for its extrapolation to mean anything.
      bool own_ok = true;
      for (size_t k = 0; k < from.size() && own_ok; ++k) {
        own_ok = off_site(lattice(to[k]), A.sites[k]) < kSiteTolerance;
      }
      if (!own_ok) break;
      std::set<Site> taken(A.sites.begin(), A.sites.end());
      int imin = std::numeric_limits<int>::max(), imax = std::numeric_limits<int>::min();
      int jmin = imin, jmax = imax;
      for (const auto& site : A.sites) {
        imin = std::min(imin, site.first);
        imax = std::max(imax, site.first);
        jmin = std::min(jmin, site.second);
        jmax = std::max(jmax, site.second);
      }
      auto fits_grid = [&](const Site& s) {
        const int ei = std::max(imax, s.first) - std::min(imin, s.first) + 1;
        const int ej = std::max(jmax, s.second) - std::min(jmin, s.second) + 1;
        return std::min(ei, ej) <= short_side && std::max(ei, ej) <= long_side &&
               s.first >= imin - 1 && s.first <= imax + 1 && s.second >= jmin - 1 &&
               s.second <= jmax + 1;
      };
      for (size_t f = 0; f < pts.size(); ++f) {
        if (owner[f] >= 0) continue;
        const Eigen::Vector2d l = lattice(pts[f]);
        const Site site = nearest_site(l);
        if (off_site(l, site) >= kLoneTolerance || !fits_grid(site) || taken.count(site)) continue;
        taken.insert(site);
        A.features.push_back(static_cast<int>(f));
        A.sites.push_back(site);
        owner[f] = static_cast<int>(a);
        changed = true;
      }
      for (size_t b = a + 1; b < comps.size() && !changed; ++b) {
        // Most of the piece must fit; the features that do not (clutter that joined the piece)
        // are left out.
        const Component& B = comps[b];
        std::vector<Site> mapped;
        std::vector<int> joined, left_out;
        std::set<Site> used = taken;
        for (int f : B.features) {
          const Eigen::Vector2d l = lattice(pts[f]);
          const Site site = nearest_site(l);
          if (off_site(l, site) < kSiteTolerance && used.insert(site).second) {
            mapped.push_back(site);
            joined.push_back(f);
          } else {
            left_out.push_back(f);
          }
        }
        if (5 * left_out.size() > B.features.size()) continue;
        for (int f : joined) owner[f] = static_cast<int>(a);
        for (int f : left_out) owner[f] = -1;
        A.features.insert(A.features.end(), joined.begin(), joined.end());
        A.sites.insert(A.sites.end(), mapped.begin(), mapped.end());
        comps.erase(comps.begin() + static_cast<std::ptrdiff_t>(b));
        for (size_t c = b; c < comps.size(); ++c) {
          for (int f : comps[c].features) owner[f] = static_cast<int>(c);
        }
        changed = true;
      }
    }
  }
}

// Re-expresses a component's sites in the lattice basis along the grid's rows and columns: of the
// unimodular changes of basis with entries in [-2, 2], the one whose bounding box is smallest
// (a reduced basis of a sheared lattice image may run along a diagonal of the grid).
void align_basis(Component& c) {
  constexpr int kMaxEntry = 2;
  int best_area = std::numeric_limits<int>::max();
  int best_cost = 0;
  Eigen::Matrix2i best = Eigen::Matrix2i::Identity();
  for (int a = -kMaxEntry; a <= kMaxEntry; ++a) {
    for (int b = -kMaxEntry; b <= kMaxEntry; ++b) {
      for (int cc = -kMaxEntry; cc <= kMaxEntry; ++cc) {
        for (int d = -kMaxEntry; d <= kMaxEntry; ++d) {
          if (std::abs(a * d - b * cc) != 1) continue;
          Eigen::Matrix2i U;
          U << a, b, cc, d;
          int imin = std::numeric_limits<int>::max(), imax = std::numeric_limits<int>::min();
          int jmin = imin, jmax = imax;
          for (const auto& s : c.sites) {
            const Eigen::Vector2i v = U * Eigen::Vector2i(s.first, s.second);
            imin = std::min(imin, v.x());
            imax = std::max(imax, v.x());
            jmin = std::min(jmin, v.y());
            jmax = std::max(jmax, v.y());
          }
          const int area = (imax - imin + 1) * (jmax - jmin + 1);
          const int cost = std::abs(a) + std::abs(b) + std::abs(cc) + std::abs(d);
          if (area < best_area || (area == best_area && cost < best_cost)) {
            best_area = area;
            best_cost = cost;
            best = U;
          }
        }
      }
    }
  }
  for (auto& s : c.sites) {
    const Eigen::Vector2i v = best * Eigen::Vector2i(s.first, s.second);
    s = {v.x(), v.y()};
  }
}

// ---------------------------------------------------------------------------------------------
// Labelling.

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

  LatticeGrower grower(features_px, options.lattice_tolerance);
  std::vector<Component> all = grower.grow_all();
  auto by_size = [](const Component& a, const Component& b) {
    return a.features.size() > b.features.size();
  };
  std::sort(all.begin(), all.end(), by_size);
  for (auto& c : all) align_basis(c);  // extents for the merge are taken in the grid's basis
  int short_side = 0, long_side = 0;
  for (const auto& pl : target.planes) {
    short_side = std::max(short_side, std::min(pl.rows, pl.columns));
    long_side = std::max(long_side, std::max(pl.rows, pl.columns));
  }
  merge_components(all, features_px, short_side, long_side);
  std::sort(all.begin(), all.end(), by_size);
  std::vector<Component> comps;
  for (auto& c : all) {
    if (static_cast<int>(c.features.size()) < min_component) continue;
    align_basis(c);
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

namespace {

// A single-channel 8-bit, 16-bit or float copy of the image; empty for anything else.
cv::Mat single_channel(const cv::Mat& image) {
  if (image.empty()) return {};
  const int depth = image.depth();
  if (depth != CV_8U && depth != CV_16U && depth != CV_32F) return {};
  if (image.channels() == 1) return image;
  cv::Mat gray;
  if (image.channels() == 3) {
    cv::cvtColor(image, gray, cv::COLOR_BGR2GRAY);
  } else if (image.channels() == 4) {
    cv::cvtColor(image, gray, cv::COLOR_BGRA2GRAY);
  }
  return gray;
}

// An 8-bit BGR copy for drawing, grey levels stretched from the image's own range for deep images.
cv::Mat to_bgr8(const cv::Mat& image) {
  const cv::Mat gray = single_channel(image);
  if (gray.empty()) return {};
  cv::Mat g8;
  if (gray.depth() == CV_8U) {
    g8 = gray;
  } else {
    double lo = 0.0, hi = 0.0;
    cv::minMaxLoc(gray, &lo, &hi);
    const double scale = hi > lo ? 255.0 / (hi - lo) : 1.0;
    gray.convertTo(g8, CV_8U, scale, -lo * scale);
  }
  cv::Mat bgr;
  cv::cvtColor(g8, bgr, cv::COLOR_GRAY2BGR);
  return bgr;
}

constexpr int kShift = 4;  // sub-pixel drawing: coordinates in 1/16 px
cv::Point fixed(const Eigen::Vector2d& p) {
  return cv::Point(static_cast<int>(std::lround(p.x() * (1 << kShift))),
                   static_cast<int>(std::lround(p.y() * (1 << kShift))));
}

const cv::Scalar kPlaneColours[] = {{60, 220, 60}, {230, 200, 40}, {220, 80, 220}, {40, 200, 240}};

}  // namespace

cv::Mat draw_detection_overlay(const cv::Mat& image, const DetectionResult& detection,
                               const Point2List& residuals_px, double residual_scale) {
  cv::Mat out = to_bgr8(image);
  if (out.empty()) return out;
  const double scale = std::max(1.0, std::min(out.cols, out.rows) / 1000.0);
  const int thick = static_cast<int>(std::lround(scale));
  for (size_t k = 0; k < detection.candidates_px.size(); ++k) {
    const bool in_grid =
        k < detection.candidate_component.size() && detection.candidate_component[k] >= 0;
    cv::circle(out, fixed(detection.candidates_px[k]), static_cast<int>(6 * scale * (1 << kShift)),
               in_grid ? cv::Scalar(0, 140, 255) : cv::Scalar(160, 160, 160), thick, cv::LINE_AA,
               kShift);
  }
  for (size_t k = 0; k < detection.points.size(); ++k) {
    const DetectedPoint& p = detection.points[k];
    const cv::Scalar colour = kPlaneColours[std::max(0, p.plane) % 4];
    const Eigen::Vector2d q = p.image_px;
    const double arm = 5 * scale;
    cv::line(out, fixed(q - Eigen::Vector2d(arm, 0)), fixed(q + Eigen::Vector2d(arm, 0)), colour,
             thick, cv::LINE_AA, kShift);
    cv::line(out, fixed(q - Eigen::Vector2d(0, arm)), fixed(q + Eigen::Vector2d(0, arm)), colour,
             thick, cv::LINE_AA, kShift);
    cv::putText(out, std::to_string(p.id),
                cv::Point(static_cast<int>(q.x() + 6 * scale), static_cast<int>(q.y() - 6 * scale)),
                cv::FONT_HERSHEY_SIMPLEX, 0.35 * scale, colour, thick, cv::LINE_AA);
    if (k < residuals_px.size() && residuals_px[k].allFinite()) {
      cv::arrowedLine(out, fixed(q), fixed(q + residual_scale * residuals_px[k]),
                      cv::Scalar(40, 40, 255), thick, cv::LINE_AA, kShift, 0.2);
    }
  }
  std::string text = detection.diagnostics.summary;
  if (!residuals_px.empty()) {
    std::ostringstream os;
    os << text << "; residuals x" << residual_scale;
    text = os.str();
  }
  if (!text.empty()) {
    const double font = 0.5 * scale;
    int baseline = 0;
    const cv::Size size = cv::getTextSize(text, cv::FONT_HERSHEY_SIMPLEX, font, thick, &baseline);
    cv::rectangle(out, cv::Rect(0, 0, std::min(out.cols, size.width + 12), size.height + 14),
                  cv::Scalar(0, 0, 0), cv::FILLED);
    const bool failed = detection.diagnostics.failure != DetectionFailure::kNone;
    cv::putText(out, text, cv::Point(6, size.height + 6), cv::FONT_HERSHEY_SIMPLEX, font,
                failed ? cv::Scalar(60, 60, 255) : cv::Scalar(255, 255, 255), thick, cv::LINE_AA);
  }
  return out;
}

cv::Mat draw_detection_overlay(const cv::Mat& image, const DetectionResult& detection,
                               const Target& target, const Camera& camera, double residual_scale) {
  const Point3List world = target.points();
  Point2List res;
  res.reserve(detection.points.size());
  for (const auto& p : detection.points) {
    const auto q = camera.project(world.at(p.id));
    res.push_back(q ? Eigen::Vector2d(*q - p.image_px)
                    : Eigen::Vector2d::Constant(std::numeric_limits<double>::quiet_NaN()));
  }
  return draw_detection_overlay(image, detection, res, residual_scale);
}

DetectionResult detect_target(const cv::Mat& image, const Target& target,
                              const DetectOptions& options) {
  const cv::Mat gray = single_channel(image);
  if (gray.empty()) {
    DetectionResult empty;
    empty.feature = target.feature;
    std::ostringstream os;
    if (image.empty()) {
      os << "the image is empty (" << image.cols << " x " << image.rows
         << " pixels); check the capture or the image file";
    } else {
      os << "unsupported image type (" << image.channels() << " channels, depth " << image.depth()
         << "); give an 8- or 16-bit grey or colour image";
    }
    empty.diagnostics.failure = DetectionFailure::kEmptyImage;
    empty.diagnostics.summary = os.str();
    throw TargetDetectionError(DetectionFailure::kEmptyImage, os.str(), empty, cv::Mat());
  }
  std::vector<Eigen::Vector2d> features;
  if (target.feature == TargetFeature::kDots) {
    for (const auto& d : find_dots(gray, options.dots)) features.push_back(d.centre_px);
  } else {
    for (const auto& c : find_corners(gray, options.corners)) features.push_back(c.position_px);
  }
  try {
    return identify_target_points(features, target, ImageSize{gray.cols, gray.rows}, options.grid);
  } catch (const TargetDetectionError& e) {
    DetectionResult partial = e.partial();
    partial.diagnostics.summary = e.what();
    cv::Mat overlay = draw_detection_overlay(image, partial);
    throw TargetDetectionError(e.failure(), e.what(), std::move(partial), std::move(overlay));
  }
}

cv::Mat load_target_image(const std::string& path) {
  // The declared size is checked before decoding (calib/image_file.h); the calibration's size is
  // not known yet, so the documented maximum applies. Colour is kept for the overlay.
  return read_image(path, "target image");
}

void save_overlay(const std::string& path, const cv::Mat& overlay) {
  bool ok = false;
  try {
    ok = !overlay.empty() && cv::imwrite(path, overlay);
  } catch (const cv::Exception& e) {
    throw CalibError(path + ": cannot write the overlay image (" + e.what() + ")");
  }
  if (!ok) {
    throw CalibError(path +
                     ": cannot write the overlay image; check that the directory exists "
                     "and is writable, and that the name ends in .png");
  }
}

namespace {

DetectionResult detect_named(const cv::Mat& image, const Target& target,
                             const DetectOptions& options, const std::string& name) {
  try {
    return detect_target(image, target, options);
  } catch (const TargetDetectionError& e) {
    throw TargetDetectionError(e.failure(), name + " image: " + e.what(), e.partial(), e.overlay());
  }
}

// Recalibrations after the perspective correction stop when it changes by less than this.
constexpr double kBiasSettledPx = 1e-4;
constexpr int kMaxBiasIterations = 5;

}  // namespace

ImageCalibration calibrate_from_image(const cv::Mat& image, const Target& target,
                                      const RefineOptions& options, const DetectOptions& detect,
                                      const std::string& name) {
  ImageCalibration out;
  out.detection = detect_named(image, target, detect, name);
  const ImageSize size{image.cols, image.rows};
  const Point3List world = out.detection.world(target);
  out.calibration = calibrate_camera(world, out.detection.image(), size, options, name);
  if (target.feature != TargetFeature::kDots) return out;
  Point2List previous = out.detection.image();
  for (int it = 0; it < kMaxBiasIterations; ++it) {
    out.max_bias_px = correct_perspective_bias(out.detection, target, out.calibration.camera);
    const Point2List now = out.detection.image();
    out.calibration = calibrate_camera(world, now, size, options, name);
    ++out.bias_iterations;
    double change = 0.0;
    for (size_t k = 0; k < now.size(); ++k) {
      change = std::max(change, (now[k] - previous[k]).norm());
    }
    previous = now;
    if (change < kBiasSettledPx) break;
  }
  return out;
}

StereoImageCalibration calibrate_from_images(const cv::Mat& left, const cv::Mat& right,
                                             const Target& target, const RefineOptions& options,
                                             const DetectOptions& detect) {
  StereoImageCalibration out;
  out.left = detect_named(left, target, detect, "left");
  out.right = detect_named(right, target, detect, "right");
  for (const auto& p : out.left.points) {
    if (out.right.find(p.id)) out.ids.push_back(p.id);
  }
  const Point3List all = target.points();
  Point3List world;
  for (int id : out.ids) world.push_back(all[id]);
  auto pixels = [&](const DetectionResult& d) {
    Point2List px;
    for (int id : out.ids) px.push_back(d.find(id)->image_px);
    return px;
  };
  const ImageSize ls{left.cols, left.rows}, rs{right.cols, right.rows};
  out.stereo = calibrate_stereo(world, pixels(out.left), pixels(out.right), ls, rs, options);
  if (target.feature != TargetFeature::kDots) return out;
  Point2List prev_l = pixels(out.left), prev_r = pixels(out.right);
  for (int it = 0; it < kMaxBiasIterations; ++it) {
    out.max_bias_px =
        std::max(correct_perspective_bias(out.left, target, out.stereo.left.camera),
                 correct_perspective_bias(out.right, target, out.stereo.right.camera));
    const Point2List l = pixels(out.left), r = pixels(out.right);
    out.stereo = calibrate_stereo(world, l, r, ls, rs, options);
    ++out.bias_iterations;
    double change = 0.0;
    for (size_t k = 0; k < l.size(); ++k) {
      change = std::max({change, (l[k] - prev_l[k]).norm(), (r[k] - prev_r[k]).norm()});
    }
    prev_l = l;
    prev_r = r;
    if (change < kBiasSettledPx) break;
  }
  return out;
}

}  // namespace station::calib
