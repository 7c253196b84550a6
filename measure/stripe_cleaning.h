// The cleaning every extractor ends with: joining, smoothness rejection, the longest polylines.
#pragma once

#include <cstdint>
#include <utility>
#include <vector>

#include "measure/stripe_options.h"
#include "measure/stripe_polylines.h"

namespace station::measure {

// The cleaning every extractor ends with: joins polylines across small gaps, rejects points far
// from a local quadratic fit, drops short polylines and keeps the longest max_polylines. Holds its
// scratch buffers so that repeated calls do not allocate.
class PolylineCleaner {
 public:
  void clean(const StripeOptions& options, Polylines* lines, StripeStats* stats);

 private:
  void join(const StripeOptions& options, Polylines* lines, StripeStats* stats);
  void reject_rough(const StripeOptions& options, Polylines* lines, StripeStats* stats);
  void keep_longest(const StripeOptions& options, Polylines* lines, StripeStats* stats);
  void trim_ends(const StripeOptions& options, Polylines* lines, StripeStats* stats);

  Polylines scratch_;
  // A polyline end in the join's grid of max_gap_px cells: only ends in neighbouring cells can be
  // joined, so the search costs in proportion to the ends, not to their square.
  struct End {
    double x, y;    // the end point
    double tx, ty;  // unit tangent pointing out of the polyline
    std::int64_t cell;
    int id;  // 2 * polyline + (0 front, 1 back)
  };
  std::vector<End> ends_;
  std::vector<End> by_cell_;
  struct JoinCandidate {
    double gap;
    int end_a;  // 2 * polyline + (0 front, 1 back)
    int end_b;
  };
  std::vector<JoinCandidate> candidates_;
  std::vector<int> partner_;  // per end: the end it is joined to, or -1
  std::vector<int> group_;    // union-find over polylines
  std::vector<char> emitted_;
  // Per point: its offset from the local fit of its neighbours (HankelLdlt's and, when a
  // comparison needs it, fit_local_quadratic's), and whether its window changed.
  struct Residual {
    double fast = 0.0;
    double exact = 0.0;
    char exact_known = 0;
    char stale = 1;
  };
  std::vector<Residual> residuals_, next_residuals_;
  std::vector<char> keep_;
  std::vector<std::pair<double, int>> lengths_;
};

}  // namespace station::measure
