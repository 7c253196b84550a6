// Fuzz target: stationd's configuration (TOML through toml++) and its --set overrides, as
// daemon::load_config reads them (it hands the file's text to parse_config).
//
// Input: the TOML text; bytes after the first NUL, if any, are --set overrides, one a line
// ("section.key=value"), as stationd takes them from its command line.
#include <cstddef>
#include <cstdint>
#include <string>
#include <string_view>
#include <vector>

#include <nlohmann/json.hpp>

#include "daemon/config.h"
#include "fuzz/fuzz_support.h"

namespace {

using station::daemon::Config;
using station::daemon::ConfigError;

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::string_view input(reinterpret_cast<const char*>(data), size);
  const std::size_t nul = input.find('\0');
  const std::string_view toml = input.substr(0, nul);
  std::vector<std::string> overrides;
  if (nul != std::string_view::npos) {
    std::string_view rest = input.substr(nul + 1);
    while (!rest.empty()) {
      const std::size_t end = rest.find('\n');
      overrides.emplace_back(rest.substr(0, end));
      rest = end == std::string_view::npos ? std::string_view() : rest.substr(end + 1);
    }
  }
  Config config;
  try {
    // A base directory that does not exist: paths resolve as text, nothing is opened.
    config =
        station::daemon::parse_config(toml, "fuzz.toml", "/nonexistent/station-fuzz", overrides);
  } catch (const ConfigError& e) {
    if (std::string_view(e.what()).empty()) station::fuzz::fail("a ConfigError without a message");
    return 0;
  }
  // What stationctl status and a SIGHUP reload do with an accepted config.
  const nlohmann::json j = station::daemon::to_json(config);
  (void)j.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace);
  if (!station::daemon::changed_keys(config, config).empty())
    station::fuzz::fail("changed_keys(c, c) is not empty");
  return 0;
}
