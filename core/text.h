// Text for messages shared by every module.
#pragma once

#include <functional>
#include <string>
#include <string_view>

namespace station {

// The names of `items` joined for a message, "a, b or c", each between `quote`s; `name` gives an
// item's name (the item itself by default; a member pointer works too).
template <class Range, class Name = std::identity>
std::string choice_list(const Range& items, Name name = {}, std::string_view quote = "") {
  std::string out;
  const auto n = static_cast<std::size_t>(std::size(items));
  std::size_t i = 0;
  for (const auto& item : items) {
    if (i > 0) out += i + 1 == n ? " or " : ", ";
    out.append(quote).append(std::string_view(std::invoke(name, item))).append(quote);
    ++i;
  }
  return out;
}

}  // namespace station
