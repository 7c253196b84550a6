// Lattice growing (steps 1 and 2 of GridOptions' method, calib/target_detect.h): seeds, growth
// by local homographies, joining the pieces of a grid, and the grid's row and column basis.
#include "calib/target_detect_detail.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <limits>
#include <map>
#include <optional>
#include <set>
#include <utility>

#include <Eigen/Dense>

#include "calib/normalize.h"

namespace station::calib::detail {
namespace {

double cross2(const Eigen::Vector2d& a, const Eigen::Vector2d& b) {
  return a.x() * b.y() - a.y() * b.x();
}

// Plane-to-image homography from lattice coordinates by the normalised DLT (Hartley & Zisserman,
// Multiple View Geometry, 2nd ed., alg. 4.2). Not cv::findHomography: it refines the linear
// solution by Levenberg-Marquardt, which costs three times as much here, where the growth fits
// one homography per site, and moves borderline lattice decisions on cluttered images.
std::optional<Eigen::Matrix3d> fit_homography(const std::vector<Eigen::Vector2d>& from,
                                              const std::vector<Eigen::Vector2d>& to) {
  const Eigen::Matrix3d Tf = normalization<2>(from, Spread::kMeanDistance, std::sqrt(2.0)).matrix();
  const Eigen::Matrix3d Tt = normalization<2>(to, Spread::kMeanDistance, std::sqrt(2.0)).matrix();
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

}  // namespace

std::vector<Component> grow_lattice(const std::vector<Eigen::Vector2d>& pts, double tolerance) {
  return LatticeGrower(pts, tolerance).grow_all();
}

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

}  // namespace station::calib::detail
