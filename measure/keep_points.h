// The points that pass a test, kept in order with the lists that run parallel to them: the
// compaction the pipeline's point gates share (measure/sheet_outliers.h, measure/grazing_gate.h).
#pragma once

#include <cstddef>
#include <tuple>

#include "calib/dlt.h"

namespace station::measure {

// Keeps the entries k of `points` for which keep(k) is true, in their order, and the same entries
// of each `parallel` list (a std::vector; one that is null or not the points' length is left
// alone). keep(k) is called once for each k in increasing order, before entry k is moved, so it
// may read (*points)[k]. Returns how many entries were dropped.
template <typename Keep, typename... Lists>
std::size_t keep_points(calib::Point3List* points, Keep&& keep, Lists*... parallel) {
  const std::size_t n = points->size();
  const auto usable = [n](auto* list) {
    return list != nullptr && list->size() == n ? list : nullptr;
  };
  const auto lists = std::make_tuple(usable(parallel)...);
  std::size_t kept = 0;
  for (std::size_t k = 0; k < n; ++k) {
    if (!keep(k)) continue;
    (*points)[kept] = (*points)[k];
    std::apply(
        [&](auto*... list) {
          ((list != nullptr ? void((*list)[kept] = (*list)[k]) : void()), ...);
        },
        lists);
    ++kept;
  }
  points->resize(kept);
  std::apply([&](auto*... list) { ((list != nullptr ? list->resize(kept) : void()), ...); }, lists);
  return n - kept;
}

}  // namespace station::measure
