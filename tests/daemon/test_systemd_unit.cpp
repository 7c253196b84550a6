// stationd.service checked by systemd's own tools (verify, offline security score) and by what
// the daemon relies on, and the install rules checked by installing into a temporary DESTDIR.
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <map>
#include <regex>
#include <set>
#include <sstream>
#include <string>
#include <vector>

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include "tests/support/child_process.h"
#include "tests/support/files.h"
#include "tests/support/run_command.h"

namespace station::daemon {
namespace {

namespace fs = std::filesystem;
using test_support::find_program;
using test_support::run_command;
using ::testing::HasSubstr;

constexpr double kMaxExposure = 2.0;  // systemd-analyze security: 0 (locked down) .. 10 (open)

const std::string kBinaryDir = STATION_BINARY_DIR;
const std::string kUnit = kBinaryDir + "/systemd/stationd.service";  // as CMake configured it
const std::string kStationd = kBinaryDir + "/daemon/stationd";
const fs::path kSourceDir = fs::path(STATION_TEST_DATA_DIR).parent_path().parent_path();

using test_support::read_text;
using test_support::shell_quote;

// Every "Key=value" of the unit, in order (comments and section headers left out).
std::multimap<std::string, std::string> settings(const std::string& text) {
  std::multimap<std::string, std::string> out;
  std::istringstream lines(text);
  std::string line;
  while (std::getline(lines, line)) {
    if (line.empty() || line[0] == '#' || line[0] == ';' || line[0] == '[') continue;
    const auto eq = line.find('=');
    if (eq != std::string::npos) out.emplace(line.substr(0, eq), line.substr(eq + 1));
  }
  return out;
}

std::string one(const std::multimap<std::string, std::string>& s, const std::string& key) {
  if (s.count(key) != 1) return "<" + std::to_string(s.count(key)) + " times>";
  return s.find(key)->second;
}

// A copy of the unit in a scratch directory whose ExecStart runs `program` (systemd-analyze
// verify checks that the binary exists, and the installed path is not there in a build).
std::string unit_copy(const std::string& dir, const std::string& program) {
  std::string text = read_text(kUnit);
  const std::regex exec_start(R"(^ExecStart=\S+)", std::regex::multiline);
  text = std::regex_replace(text, exec_start, "ExecStart=" + program);
  const std::string path = dir + "/stationd.service";
  std::ofstream(path) << text;
  return path;
}

std::string systemd_analyze() { return find_program("systemd-analyze", {"/usr/bin", "/bin"}); }

TEST(SystemdUnit, DeclaresWhatStationdReliesOn) {
  ASSERT_TRUE(fs::exists(kUnit)) << kUnit << " was not configured";
  const std::string text = read_text(kUnit);
  EXPECT_FALSE(std::regex_search(text, std::regex("@[A-Z_]+@"))) << "a placeholder is left";
  const auto s = settings(text);
  EXPECT_EQ(one(s, "Type"), "notify");
  EXPECT_EQ(one(s, "NotifyAccess"), "main");
  EXPECT_EQ(one(s, "WatchdogSec"), "10");
  EXPECT_EQ(one(s, "Restart"), "on-failure");
  EXPECT_EQ(one(s, "TimeoutStopSec"), "5");
  EXPECT_EQ(one(s, "ExecReload"), "kill -HUP $MAINPID");
  EXPECT_THAT(one(s, "ExecStart"),
              ::testing::MatchesRegex("/.*/bin/stationd --config /.*etc/stationd/stationd.toml"));
  EXPECT_EQ(one(s, "User"), "stationd");
  EXPECT_EQ(one(s, "Group"), "stationd");
  EXPECT_EQ(one(s, "SupplementaryGroups"), "video gpio dialout");
  EXPECT_EQ(one(s, "StateDirectory"), "stationd");
  EXPECT_EQ(one(s, "ConfigurationDirectory"), "stationd");
  EXPECT_EQ(one(s, "RuntimeDirectory"), "stationd");
  EXPECT_EQ(one(s, "DevicePolicy"), "closed");
  std::set<std::string> devices;
  for (auto [it, end] = s.equal_range("DeviceAllow"); it != end; ++it) devices.insert(it->second);
  EXPECT_EQ(devices, (std::set<std::string>{"char-gpiochip rw", "char-video4linux rw",
                                            "char-usb_device rw", "char-ttyS rw",
                                            "char-ttyUSB rw"}));
  EXPECT_EQ(one(s, "AmbientCapabilities"), "CAP_NET_BIND_SERVICE");
  EXPECT_EQ(one(s, "CapabilityBoundingSet"), "CAP_NET_BIND_SERVICE");
  EXPECT_EQ(one(s, "UMask"), "0027");
  EXPECT_EQ(one(s, "ProtectSystem"), "strict");
}

TEST(SystemdUnit, SystemdAnalyzeVerifyPasses) {
  const std::string analyze = systemd_analyze();
  if (analyze.empty()) GTEST_SKIP() << "systemd-analyze not found (Debian package systemd)";
  ASSERT_TRUE(fs::exists(kStationd)) << kStationd << " is not built";
  const test_support::TempDir scratch_verify("verify");
  const std::string unit = unit_copy(scratch_verify.path().string(), kStationd);
  const auto r = run_command(shell_quote(analyze) + " verify " + shell_quote(unit));
  EXPECT_EQ(r.status, 0) << r.err;
  // Unknown keys and bad values are warnings with status 0: none may name our unit.
  EXPECT_THAT(r.out + r.err, ::testing::Not(HasSubstr("stationd.service"))) << r.out << r.err;
}

TEST(SystemdUnit, SystemdAnalyzeVerifyCatchesAMissingProgram) {
  // The check above can fail: the same unit with a program that is not there is refused.
  const std::string analyze = systemd_analyze();
  if (analyze.empty()) GTEST_SKIP() << "systemd-analyze not found (Debian package systemd)";
  const test_support::TempDir scratch_verify_missing("verify_missing");
  const std::string dir = scratch_verify_missing.path().string();
  const std::string unit = unit_copy(dir, dir + "/no-such-stationd");
  const auto r = run_command(shell_quote(analyze) + " verify " + shell_quote(unit));
  EXPECT_NE(r.status, 0);
  EXPECT_THAT(r.err, HasSubstr("no-such-stationd"));
}

// The overall exposure that `systemd-analyze security --offline=true` gives the unit at `path`,
// or a negative number with the output in `failure`.
double exposure_of(const std::string& analyze, const std::string& path, std::string& failure) {
  const auto r = run_command(shell_quote(analyze) + " security --offline=true --no-pager " +
                             shell_quote(path));
  const std::regex overall(R"(Overall exposure level for stationd\.service: ([0-9]+\.[0-9]+))");
  std::smatch m;
  if (r.status != 0 || !std::regex_search(r.out, m, overall)) {
    failure = "status " + std::to_string(r.status) + "\n" + r.out + r.err;
    return -1;
  }
  return std::stod(m[1]);
}

TEST(SystemdUnit, SecurityExposureIsAtMost2) {
  const std::string analyze = systemd_analyze();
  if (analyze.empty()) GTEST_SKIP() << "systemd-analyze not found (Debian package systemd)";
  std::string failure;
  const test_support::TempDir scratch_security("security");
  const double exposure =
      exposure_of(analyze, unit_copy(scratch_security.path().string(), kStationd), failure);
  ASSERT_GE(exposure, 0.0) << failure;
  EXPECT_LE(exposure, kMaxExposure);

  // The score reads the settings: the same service without its hardening is far past the limit.
  const test_support::TempDir scratch_security_bare("security_bare");
  const std::string bare = scratch_security_bare.path().string() + "/stationd.service";
  std::ofstream(bare) << "[Service]\nType=notify\nExecStart=" << kStationd << "\n";
  const double bare_exposure = exposure_of(analyze, bare, failure);
  ASSERT_GE(bare_exposure, 0.0) << failure;
  EXPECT_GT(bare_exposure, 5.0);
}

TEST(SystemdUnit, InstallPutsEveryFileInItsPlace) {
  const std::string cmake = find_program("cmake");
  if (cmake.empty()) GTEST_SKIP() << "cmake not found";
  const test_support::TempDir scratch_install("install");
  const std::string destdir = scratch_install.path().string();
  const std::string prefix = "/opt/stationd-test";
  const std::string install = "DESTDIR=" + shell_quote(destdir) + " " + shell_quote(cmake) +
                              " --install " + shell_quote(kBinaryDir) +
                              " --component service --prefix " + prefix;
  auto r = run_command(install);
  ASSERT_EQ(r.status, 0) << r.out << r.err;
  const fs::path root = fs::path(destdir) / prefix.substr(1);

  // Under the prefix: sysusers, tmpfiles, the example configs, the documentation.
  EXPECT_EQ(read_text(root / "lib/sysusers.d/stationd.conf"),
            read_text(kSourceDir / "systemd/sysusers.conf"));
  EXPECT_EQ(read_text(root / "lib/tmpfiles.d/stationd.conf"),
            read_text(kSourceDir / "systemd/tmpfiles.conf"));
  for (const auto& entry : fs::directory_iterator(kSourceDir / "docs")) {
    if (entry.path().extension() != ".md") continue;
    const fs::path installed = root / "share/doc/stationd" / entry.path().filename();
    EXPECT_TRUE(fs::exists(installed) && read_text(installed) == read_text(entry.path()))
        << installed << " is missing or differs (a new doc needs a rebuild to be globbed)";
  }
  EXPECT_TRUE(fs::exists(root / "share/doc/stationd/operations.md"));

  // The unit: under the prefix, or the distribution's directory for a /usr build.
  std::vector<fs::path> units;
  for (const auto& entry : fs::recursive_directory_iterator(destdir))
    if (entry.path().filename() == "stationd.service") units.push_back(entry.path());
  ASSERT_EQ(units.size(), 1u);
  EXPECT_THAT(units[0].string(), ::testing::EndsWith("lib/systemd/system/stationd.service"));
  EXPECT_EQ(read_text(units[0]), read_text(kUnit));

  // The configs, once they are in the source tree: the sim example under share/, the production
  // one in the sysconf directory that ExecStart names (absolute, so under DESTDIR alone).
  const fs::path source_config = kSourceDir / "systemd/stationd.toml";
  EXPECT_EQ(read_text(root / "share/stationd/target.yaml"),
            read_text(kSourceDir / "systemd/target.yaml"));
  if (fs::exists(kSourceDir / "systemd/stationd.sim.toml")) {
    EXPECT_EQ(read_text(root / "share/stationd/stationd.sim.toml"),
              read_text(kSourceDir / "systemd/stationd.sim.toml"));
  }
  if (fs::exists(source_config)) {
    const auto s = settings(read_text(kUnit));
    const std::string exec_start = one(s, "ExecStart");
    const std::string config = exec_start.substr(exec_start.find("--config ") + 9);
    const fs::path installed = fs::path(destdir) / config.substr(1);
    EXPECT_EQ(read_text(installed), read_text(source_config)) << installed;
    EXPECT_EQ(read_text(root / "share/stationd/stationd.toml"), read_text(source_config));

    // A site's edited config survives the next install.
    std::ofstream(installed, std::ios::app) << "# edited on site\n";
    r = run_command(install);
    ASSERT_EQ(r.status, 0) << r.out << r.err;
    EXPECT_THAT(read_text(installed), ::testing::EndsWith("# edited on site\n"));
    EXPECT_THAT(r.out, HasSubstr("Keeping: " + installed.string()));
  }
}

}  // namespace
}  // namespace station::daemon
