// OptionReader: parsing, range checks and the one wording of option errors.
#include "drivers/backend_options.h"

#include <algorithm>
#include <charconv>
#include <cmath>
#include <sstream>
#include <utility>

#include "core/text.h"
#include "drivers/error.h"

namespace station::drivers {
namespace {

// The on/off spellings every backend takes, compared in lower case.
constexpr std::string_view kOn[] = {"on", "true", "yes", "1"};
constexpr std::string_view kOff[] = {"off", "false", "no", "0"};
constexpr std::string_view kFlagSpellings = "on/off, true/false, yes/no or 1/0";

std::string lower(std::string_view text) {
  std::string out(text);
  std::transform(out.begin(), out.end(), out.begin(), [](unsigned char c) {
    return static_cast<char>(c >= 'A' && c <= 'Z' ? c - 'A' + 'a' : c);
  });
  return out;
}

// Shortest readable form of a bound: 1000 rather than 1000.000000.
std::string format_number(double x) {
  std::ostringstream out;
  out.imbue(std::locale::classic());
  out << x;
  return out.str();
}

// "auto or " in front of what the option takes otherwise, when it takes a word too.
std::string with_word(std::string_view word, const std::string& give) {
  return word.empty() ? give : std::string(word) + " or " + give;
}

// The whole of `text` as a T, or nullopt (empty, trailing characters, overflow).
template <class T>
std::optional<T> whole(const std::string& text) {
  T value{};
  const char* first = text.data();
  const char* last = text.data() + text.size();
  const auto [end, ec] = std::from_chars(first, last, value);
  if (text.empty() || ec != std::errc() || end != last) return std::nullopt;
  return value;
}

}  // namespace

OptionReader::OptionReader(std::string device, const BackendOptions& options,
                           std::vector<std::string> known)
    : device_(std::move(device)), options_(options) {
  for (const auto& [key, value] : options_) {
    if (std::find(known.begin(), known.end(), key) != known.end()) continue;
    std::string list;
    for (const std::string& k : known) list += (list.empty() ? "" : ", ") + k;
    throw DeviceError(ErrorKind::kConfig, device_,
                      "unknown option '" + key + "'; known: " + (list.empty() ? "none" : list));
  }
}

const std::string* OptionReader::find(std::string_view key) const {
  const auto it = options_.find(key);
  return it == options_.end() ? nullptr : &it->second;
}

bool OptionReader::has(std::string_view key) const { return find(key) != nullptr; }

bool OptionReader::is(std::string_view key, std::string_view word) const {
  const std::string* value = find(key);
  return value != nullptr && *value == word;
}

std::optional<std::string> OptionReader::text(std::string_view key) const {
  const std::string* value = find(key);
  if (value == nullptr) return std::nullopt;
  return *value;
}

void OptionReader::refuse(std::string_view key, std::string_view problem,
                          std::string_view give) const {
  const std::string* value = find(key);
  throw DeviceError(ErrorKind::kConfig, device_,
                    "option " + std::string(key) + "=" + (value ? *value : std::string()) + ": " +
                        std::string(problem) + "; give " + std::string(give));
}

std::optional<bool> OptionReader::flag(std::string_view key, std::string_view word) const {
  const std::string* value = find(key);
  if (value == nullptr || (!word.empty() && *value == word)) return std::nullopt;
  const std::string v = lower(*value);
  if (std::find(std::begin(kOn), std::end(kOn), v) != std::end(kOn)) return true;
  if (std::find(std::begin(kOff), std::end(kOff), v) != std::end(kOff)) return false;
  refuse(key, "not on or off", with_word(word, std::string(kFlagSpellings)));
}

std::optional<std::int64_t> OptionReader::integer(std::string_view key, std::int64_t min,
                                                  std::int64_t max, std::string_view word) const {
  const std::string* value = find(key);
  if (value == nullptr || (!word.empty() && *value == word)) return std::nullopt;
  const std::string give = with_word(
      word, "a whole number in [" + std::to_string(min) + ", " + std::to_string(max) + "]");
  const auto n = whole<std::int64_t>(*value);
  if (!n) refuse(key, "not a whole number", give);
  if (*n < min || *n > max) refuse(key, "out of range", give);
  return n;
}

std::optional<std::uint64_t> OptionReader::count(std::string_view key, std::uint64_t min,
                                                 std::uint64_t max) const {
  const std::string* value = find(key);
  if (value == nullptr) return std::nullopt;
  const std::string give =
      "a whole number in [" + std::to_string(min) + ", " + std::to_string(max) + "]";
  const auto n = whole<std::uint64_t>(*value);
  if (!n) refuse(key, "not a whole number", give);
  if (*n < min || *n > max) refuse(key, "out of range", give);
  return n;
}

std::optional<double> OptionReader::number(std::string_view key, double min, double max) const {
  const std::string* value = find(key);
  if (value == nullptr) return std::nullopt;
  const std::string give = "a number in [" + format_number(min) + ", " + format_number(max) + "]";
  const auto x = whole<double>(*value);
  if (!x || !std::isfinite(*x)) refuse(key, "not a number", give);
  if (*x < min || *x > max) refuse(key, "out of range", give);
  return x;
}

std::optional<std::chrono::milliseconds> OptionReader::duration_ms(
    std::string_view key, std::chrono::milliseconds min, std::chrono::milliseconds max) const {
  const std::string* value = find(key);
  if (value == nullptr) return std::nullopt;
  const std::string give = "a duration such as 500ms or 2s, from " + std::to_string(min.count()) +
                           "ms to " + std::to_string(max.count()) + "ms";
  std::string digits = *value;
  double scale = 1.0;
  if (digits.size() > 2 && digits.compare(digits.size() - 2, 2, "ms") == 0) {
    digits.resize(digits.size() - 2);
  } else if (digits.size() > 1 && digits.back() == 's') {
    digits.pop_back();
    scale = 1000.0;
  }
  const auto x = whole<double>(digits);
  if (!x || !std::isfinite(*x)) refuse(key, "not a duration", give);
  const double ms = std::round(*x * scale);
  if (ms < static_cast<double>(min.count()) || ms > static_cast<double>(max.count())) {
    refuse(key, "out of range", give);
  }
  return std::chrono::milliseconds(static_cast<std::int64_t>(ms));
}

std::optional<std::string> OptionReader::choice(
    std::string_view key, std::initializer_list<std::string_view> allowed) const {
  const std::string* value = find(key);
  if (value == nullptr) return std::nullopt;
  if (std::find(allowed.begin(), allowed.end(), *value) != allowed.end()) return *value;
  const std::string give = choice_list(allowed);
  refuse(key, "not one of the choices", give);
}

}  // namespace station::drivers
