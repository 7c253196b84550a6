// OptionReader: typed, checked reading of a backend's key=value options, one wording for all.
#pragma once

#include <chrono>
#include <cstdint>
#include <initializer_list>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "drivers/registry.h"

namespace station::drivers {

// Every backend reads its BackendOptions through this, so that the same value means the same
// thing on every backend and a bad one gets the same message:
//   "DEVICE: option KEY=VALUE: <what is wrong>; give <range or choices>"
// (DeviceError puts the device in front). Each getter returns nullopt when the key is absent and
// throws DeviceError(kConfig) when its value does not fit.
class OptionReader {
 public:
  // `device` names the backend or device in messages ("aravis", "sim:left"). Every key of
  // `options` must be in `known`, else DeviceError(kConfig)
  // "DEVICE: unknown option 'KEY'; known: a, b, c", so that a typo does not go unnoticed.
  OptionReader(std::string device, const BackendOptions& options, std::vector<std::string> known);

  const std::string& device() const { return device_; }
  bool has(std::string_view key) const;
  // True when `key` is given exactly as `word`: for options that take a word besides a figure
  // ("packet_size=auto").
  bool is(std::string_view key, std::string_view word) const;

  // The value as written, whatever it is (paths, names).
  std::optional<std::string> text(std::string_view key) const;
  // on/off, true/false, yes/no, 1/0, in any case. `word`, if given, is a further value the option
  // takes ("auto"): it is named in the message, and the getter returns nullopt for it.
  std::optional<bool> flag(std::string_view key, std::string_view word = {}) const;
  // A whole number in [min, max], decimal; `word` as for flag().
  std::optional<std::int64_t> integer(std::string_view key, std::int64_t min, std::int64_t max,
                                      std::string_view word = {}) const;
  // A whole number in [min, max] that may use the full unsigned 64-bit range (seeds).
  std::optional<std::uint64_t> count(std::string_view key, std::uint64_t min,
                                     std::uint64_t max) const;
  // A finite decimal number in [min, max] ("0.5", "1e3"), read the same in every locale.
  std::optional<double> number(std::string_view key, double min, double max) const;
  // "500ms", "2s", "1.5s", or a bare number of milliseconds; rounded to whole milliseconds and
  // checked against [min, max].
  std::optional<std::chrono::milliseconds> duration_ms(std::string_view key,
                                                       std::chrono::milliseconds min,
                                                       std::chrono::milliseconds max) const;
  // One of `allowed`, exactly as written there; returns the value.
  std::optional<std::string> choice(std::string_view key,
                                    std::initializer_list<std::string_view> allowed) const;

  // Throws the bad-value error for `key` as given: "option KEY=VALUE: PROBLEM; give GIVE". For a
  // check that only the backend can make (a value that parsed but does not fit another option).
  [[noreturn]] void refuse(std::string_view key, std::string_view problem,
                           std::string_view give) const;

 private:
  const std::string* find(std::string_view key) const;

  std::string device_;
  BackendOptions options_;  // A copy: a reader may outlive a temporary map.
};

}  // namespace station::drivers
