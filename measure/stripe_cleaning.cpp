// Polyline cleaning: joins across gaps, rejection of rough points, the longest polylines, trims.
#include "measure/stripe_cleaning.h"

#include <algorithm>
#include <cmath>
#include <numbers>
#include <numeric>
#include <sstream>

#include "measure/error.h"
#include "measure/stripe_local_fit.h"

namespace station::measure {

namespace {

struct EndGeometry {
  double x, y;    // the end point
  double tx, ty;  // unit tangent pointing out of the polyline
};

EndGeometry end_geometry(std::span<const StripePoint> line, bool back) {
  const int n = static_cast<int>(line.size());
  const int k = std::min(5, n - 1);
  const StripePoint& end = back ? line[n - 1] : line[0];
  const StripePoint& inner = back ? line[n - 1 - k] : line[k];
  double tx = end.x - inner.x;
  double ty = end.y - inner.y;
  const double norm = std::hypot(tx, ty);
  if (norm > 0.0) {
    tx /= norm;
    ty /= norm;
  }
  return {end.x, end.y, tx, ty};
}

// The point's offset from a quadratic fitted to its neighbours (the point itself left out), or 0
// when they give no fit: fit_local_quadratic's c0, from the one factorisation of HankelLdlt unless
// solve_spd3's verdict on the window is not certain by a margin.
double rough_residual(std::span<const StripePoint> line, int i, int k) {
  const int n = static_cast<int>(line.size());
  if (std::min(n - 1, i + k) - std::max(0, i - k) < 4) return 0.0;
  WindowSums w;
  if (!window_sums(line, i, k, 2, false, &w)) return 0.0;
  HankelLdlt f;
  f.factor(w.m, 3);
  if (!f.quadratic_clearly_regular(w.m)) {
    LocalQuadratic q;
    return fit_local_quadratic(line, i, k, false, &q) ? std::abs(q.c0) : 0.0;
  }
  double c[3];
  f.solve(w.r, 3, c);
  return std::abs(c[0]);
}

int find_root(std::vector<int>& group, int i) {
  while (group[i] != i) {
    group[i] = group[group[i]];
    i = group[i];
  }
  return i;
}

}  // namespace

void PolylineCleaner::clean(const StripeOptions& options, Polylines* lines, StripeStats* stats) {
  if (lines->size() > options.max_linked_polylines) {
    const int linked = lines->size();
    lines->clear();  // no partial result beside the error
    check_linked_polylines(options, linked, false);
  }
  join(options, lines, stats);
  reject_rough(options, lines, stats);
  keep_longest(options, lines, stats);
  trim_ends(options, lines, stats);
  stats->points = lines->total_points();
}

void PolylineCleaner::trim_ends(const StripeOptions& options, Polylines* lines,
                                StripeStats* stats) {
  if (options.trim_ends_px <= 0.0) return;
  scratch_.clear();
  for (int l = 0; l < lines->size(); ++l) {
    const auto line = (*lines)[l];
    const int n = static_cast<int>(line.size());
    int first = 0;
    double length = 0.0;
    while (first + 1 < n) {
      length += std::hypot(line[first + 1].x - line[first].x, line[first + 1].y - line[first].y);
      if (length > options.trim_ends_px) break;
      ++first;
    }
    int last = n - 1;
    length = 0.0;
    while (last > first) {
      length += std::hypot(line[last].x - line[last - 1].x, line[last].y - line[last - 1].y);
      if (length > options.trim_ends_px) break;
      --last;
    }
    // A polyline shorter than both trims together is dropped with them.
    if (last - first < 1) {
      stats->trimmed += n;
      continue;
    }
    stats->trimmed += n - (last - first + 1);
    scratch_.begin_polyline();
    for (int i = first; i <= last; ++i) scratch_.push_back(line[i]);
  }
  lines->assign(scratch_);
}

void PolylineCleaner::join(const StripeOptions& options, Polylines* lines, StripeStats* stats) {
  const int n = lines->size();
  if (n < 2 || options.max_gap_px <= 0.0) return;
  const double cos_max = std::cos(options.max_join_angle_deg * std::numbers::pi / 180.0);
  // Ends that can be joined are at most max_gap_px apart, so they lie in the same or neighbouring
  // cells of a grid of that pitch; the ends sorted by cell give each end's neighbours by binary
  // search.
  const double cell_px = std::max(options.max_gap_px, 1.0);
  constexpr std::int64_t kCellsPerRow = std::int64_t{1} << 31;
  auto cell_of = [&](double x, double y) {
    const auto cx = static_cast<std::int64_t>(std::floor(x / cell_px)) + (kCellsPerRow >> 1);
    const auto cy = static_cast<std::int64_t>(std::floor(y / cell_px)) + (kCellsPerRow >> 1);
    return cy * kCellsPerRow + cx;
  };
  ends_.clear();
  for (int a = 0; a < 2 * n; ++a) {
    const auto la = (*lines)[a / 2];
    if (la.size() < 3) continue;
    const EndGeometry e = end_geometry(la, a % 2 == 1);
    ends_.push_back({e.x, e.y, e.tx, e.ty, cell_of(e.x, e.y), a});
  }
  by_cell_.assign(ends_.begin(), ends_.end());
  std::sort(by_cell_.begin(), by_cell_.end(), [](const End& l, const End& r) {
    return l.cell != r.cell ? l.cell < r.cell : l.id < r.id;
  });
  candidates_.clear();
  for (const End& ea : ends_) {
    for (std::int64_t dy = -1; dy <= 1; ++dy) {
      for (std::int64_t dx = -1; dx <= 1; ++dx) {
        const std::int64_t cell = ea.cell + dy * kCellsPerRow + dx;
        auto it = std::lower_bound(by_cell_.begin(), by_cell_.end(), cell,
                                   [](const End& e, std::int64_t c) { return e.cell < c; });
        for (; it != by_cell_.end() && it->cell == cell; ++it) {
          const End& eb = *it;
          // Each pair once, as (lower end, higher end), and never two ends of one polyline.
          if (eb.id <= ea.id || eb.id / 2 == ea.id / 2) continue;
          const double gx = eb.x - ea.x;
          const double gy = eb.y - ea.y;
          const double gap = std::hypot(gx, gy);
          if (gap > options.max_gap_px) continue;
          // Both ends point at each other and the tangents agree: one curve broken by a gap.
          if (-(ea.tx * eb.tx + ea.ty * eb.ty) < cos_max) continue;
          if (gap > 1e-9 && ((ea.tx * gx + ea.ty * gy) / gap < cos_max ||
                             -(eb.tx * gx + eb.ty * gy) / gap < cos_max)) {
            continue;
          }
          if (static_cast<int>(candidates_.size()) >= options.max_join_candidates) {
            std::ostringstream os;
            os << "stripe: more than max_join_candidates " << options.max_join_candidates
               << " pairs of polyline ends within max_gap_px " << options.max_gap_px
               << " px of each other (" << n
               << " polylines): the frame is noise or full of short streaks; check the laser-off "
                  "frame and the exposure, or lower max_gap_px";
            throw MeasureError(os.str());
          }
          candidates_.push_back({gap, ea.id, eb.id});
        }
      }
    }
  }
  if (candidates_.empty()) return;
  std::sort(candidates_.begin(), candidates_.end(),
            [](const JoinCandidate& l, const JoinCandidate& r) {
              if (l.gap != r.gap) return l.gap < r.gap;
              return l.end_a != r.end_a ? l.end_a < r.end_a : l.end_b < r.end_b;
            });
  partner_.assign(2 * n, -1);
  group_.resize(n);
  std::iota(group_.begin(), group_.end(), 0);
  int joined = 0;
  for (const auto& c : candidates_) {
    if (partner_[c.end_a] >= 0 || partner_[c.end_b] >= 0) continue;
    const int ra = find_root(group_, c.end_a / 2);
    const int rb = find_root(group_, c.end_b / 2);
    if (ra == rb) continue;  // would close a loop
    group_[ra] = rb;
    partner_[c.end_a] = c.end_b;
    partner_[c.end_b] = c.end_a;
    ++joined;
  }
  if (joined == 0) return;
  stats->joined += joined;

  // Walk each chain from a polyline with a free end.
  scratch_.clear();
  emitted_.assign(n, 0);
  for (int start = 0; start < n; ++start) {
    if (emitted_[start]) continue;
    int entry;  // the end through which the chain enters the polyline
    if (partner_[2 * start] < 0) {
      entry = 2 * start;
    } else if (partner_[2 * start + 1] < 0) {
      entry = 2 * start + 1;
    } else {
      continue;  // inside a chain; reached from its free end
    }
    scratch_.begin_polyline();
    int cur = start;
    while (true) {
      emitted_[cur] = 1;
      const auto line = (*lines)[cur];
      const bool forward = entry % 2 == 0;
      if (forward) {
        for (const auto& p : line) scratch_.push_back(p);
      } else {
        for (auto it = line.rbegin(); it != line.rend(); ++it) scratch_.push_back(*it);
      }
      const int exit = forward ? 2 * cur + 1 : 2 * cur;
      const int next = partner_[exit];
      if (next < 0) break;
      cur = next / 2;
      entry = next;
    }
  }
  lines->assign(scratch_);
}

void PolylineCleaner::reject_rough(const StripeOptions& options, Polylines* lines,
                                   StripeStats* stats) {
  const int k = options.smooth_half_window;
  const double limit = options.max_smooth_residual_px;
  // A point's residual depends only on the points of its window, so after a removal only the
  // points within k of a removed one need a new fit; the others keep theirs.
  residuals_.assign(lines->total_points(), Residual{});
  for (int iteration = 0; iteration < 4; ++iteration) {
    keep_.assign(residuals_.size(), 1);
    int offset = 0;
    for (int l = 0; l < lines->size(); ++l) {
      const auto line = (*lines)[l];
      const int n = static_cast<int>(line.size());
      for (int i = 0; i < n; ++i) {
        Residual& r = residuals_[offset + i];
        if (!r.stale) continue;
        r = Residual{};
        r.stale = 0;
        if (n < 5) {
          r.exact_known = 1;  // no fit: 0, as fit_local_quadratic's caller has it
        } else {
          r.fast = rough_residual(line, i, k);
        }
      }
      offset += n;
    }
    // Remove only the worst point of each neighbourhood, so that one outlier does not take its
    // neighbours (whose fits it spoils) with it; iterate. A comparison closer than the fits'
    // rounding is decided on fit_local_quadratic's own residuals, which the old code compared.
    int removed = 0;
    offset = 0;
    for (int l = 0; l < lines->size(); ++l) {
      const auto line = (*lines)[l];
      const int n = static_cast<int>(line.size());
      auto value = [&](int i, bool exact) {
        Residual& r = residuals_[offset + i];
        if (!exact) return r.fast;
        if (!r.exact_known) {
          LocalQuadratic q;
          r.exact = fit_local_quadratic(line, i, k, false, &q) ? std::abs(q.c0) : 0.0;
          r.exact_known = 1;
        }
        return r.exact;
      };
      auto near = [](double a, double b) {
        return std::abs(a - b) <= 1e-7 * (1.0 + std::max(std::abs(a), std::abs(b)));
      };
      for (int i = 0; i < n; ++i) {
        double ri = value(i, false);
        if (near(ri, limit)) ri = value(i, true);
        if (ri <= limit) continue;
        bool worst = true;
        for (int j = std::max(0, i - k); j <= std::min(n - 1, i + k) && worst; ++j) {
          double a = ri, b = value(j, false);
          if (near(a, b)) a = value(i, true), b = value(j, true);
          if (b > a || (b == a && j < i)) worst = false;
        }
        if (worst) {
          keep_[offset + i] = 0;
          ++removed;
        }
      }
      offset += n;
    }
    if (removed == 0) return;
    stats->rejected_smooth += removed;
    scratch_.clear();
    next_residuals_.clear();
    offset = 0;
    for (int l = 0; l < lines->size(); ++l) {
      const auto line = (*lines)[l];
      const int n = static_cast<int>(line.size());
      const int kept =
          static_cast<int>(std::count(keep_.begin() + offset, keep_.begin() + offset + n, char{1}));
      // A kept point needs a new fit if a removed point lies within k of it: the last one before
      // it (this pass) or the first one after it (the pass back below).
      const int first_new = static_cast<int>(next_residuals_.size());
      int last_removed = -1 - k;
      scratch_.begin_polyline();
      for (int i = 0; i < n; ++i) {
        if (!keep_[offset + i]) {
          last_removed = i;
          continue;
        }
        scratch_.push_back(line[i]);
        Residual r = residuals_[offset + i];
        r.stale = kept < 5 || i - last_removed <= k;
        next_residuals_.push_back(r);
      }
      scratch_.end_polyline(1);
      int next_removed = n + k;
      int back = static_cast<int>(next_residuals_.size());
      for (int i = n - 1; i >= 0 && back > first_new; --i) {
        if (!keep_[offset + i]) {
          next_removed = i;
          continue;
        }
        --back;
        if (next_removed - i <= k) next_residuals_[back].stale = 1;
      }
      offset += n;
    }
    lines->assign(scratch_);
    residuals_.swap(next_residuals_);
  }
}

void PolylineCleaner::keep_longest(const StripeOptions& options, Polylines* lines,
                                   StripeStats* stats) {
  lengths_.clear();
  for (int l = 0; l < lines->size(); ++l) lengths_.emplace_back(lines->length_px(l), l);
  std::sort(lengths_.begin(), lengths_.end(),
            [](const auto& a, const auto& b) { return a.first > b.first; });
  scratch_.clear();
  int kept = 0;
  for (const auto& [length, l] : lengths_) {
    const auto line = (*lines)[l];
    if (length < options.min_length_px || kept >= options.max_polylines) {
      ++stats->dropped_polylines;
      stats->dropped_points += static_cast<int>(line.size());
      continue;
    }
    scratch_.begin_polyline();
    for (const auto& p : line) scratch_.push_back(p);
    ++kept;
  }
  lines->assign(scratch_);
}

}  // namespace station::measure
