// A stationctl subcommand as main sees it: its CLI11 node, what running it does, the exit codes,
// and the checks of the numbers its options take.
#pragma once

#include <cerrno>
#include <cmath>
#include <cstdlib>
#include <functional>
#include <ostream>
#include <stdexcept>
#include <string>

#include "core/error.h"

namespace CLI {
class App;
}  // namespace CLI

namespace station::daemon {

// Exit statuses of stationctl (docs/operations.md, "Exit codes"). Scripts on the line tell them
// apart; the meanings of 0 to 3 never change.
inline constexpr int kExitOk = 0;
inline constexpr int kExitFailure = 1;  // unexpected: a bug or the system, or stationd refused
inline constexpr int kExitUsage = 2;    // the user can fix it: options, files, data
// `measure`: the measurement ran but gave no valid diameter (decision `invalid`, reason printed).
// It wins over kExitSideOutput: the result itself is what a script must look at first.
inline constexpr int kExitInvalidMeasurement = 3;
// The result was printed and its file (--out) saved, but a side output (--overlay images, the
// --report overlays) could not be written; the warning on stderr names it.
inline constexpr int kExitSideOutput = 4;

// An option value the user got wrong; main prints it and exits with kExitUsage. Errors in data
// and files come as calib::CalibError and get the same treatment.
class UsageError : public Error {
 public:
  explicit UsageError(const std::string& message) : Error(ErrorCode::kUsage, message) {}
};

// One subcommand. Each command file has an add_<name>_command(CLI::App&) that declares the
// options on a new subcommand and returns this; main runs the one that was parsed.
struct Command {
  CLI::App* app = nullptr;  // owned by the parent App
  std::function<int(std::ostream& out, std::ostream& err)> run;
};

// Which numbers an option accepts beyond being finite.
enum class NumberRange { kAny, kPositive, kNonNegative };

// The number typed for `option`, in `unit` ("millimetres", "pixels"). Numeric options are read
// as text and parsed here, so that a refusal can quote what was typed: "--nominal 'nan' is not a
// finite number of millimetres; give e.g. --nominal 101.4". `example` is a valid value.
inline double parse_number(const std::string& option, const std::string& text, const char* unit,
                           NumberRange range, const char* example) {
  const std::string give = "; give e.g. " + option + " " + example;
  const char* begin = text.c_str();
  char* end = nullptr;
  const double v = std::strtod(begin, &end);
  if (text.empty() || end == begin || *end != '\0' || text.find_first_of(" \t\n") == 0) {
    throw UsageError(option + " '" + text + "' is not a number of " + unit + give);
  }
  // strtod reads "nan", "inf" and an overflow (to inf) as numbers; none is a size.
  if (!std::isfinite(v)) {
    throw UsageError(option + " '" + text + "' is not a finite number of " + unit + give);
  }
  if (range == NumberRange::kPositive && !(v > 0.0)) {
    throw UsageError(option + " '" + text + "' is not above 0; give a positive number of " + unit +
                     ", e.g. " + option + " " + example);
  }
  if (range == NumberRange::kNonNegative && v < 0.0) {
    throw UsageError(option + " '" + text + "' is negative; give 0 or more " + unit + ", e.g. " +
                     option + " " + example);
  }
  return v;
}

// A whole number typed for `option`, between min and max: "-1", "1.5", "nan" and values past
// the range are refused with the range, never wrapped or saturated.
inline long long parse_count(const std::string& option, const std::string& text, long long min,
                             long long max) {
  const std::string range =
      "; give a whole number from " + std::to_string(min) + " to " + std::to_string(max);
  const char* begin = text.c_str();
  char* end = nullptr;
  errno = 0;
  const long long v = std::strtoll(begin, &end, 10);
  if (text.empty() || end == begin || *end != '\0' || text.find_first_of(" \t\n") == 0) {
    throw UsageError(option + " '" + text + "' is not a whole number" + range);
  }
  if (errno == ERANGE || v < min || v > max) {
    throw UsageError(option + " '" + text + "' is out of range" + range);
  }
  return v;
}

}  // namespace station::daemon
