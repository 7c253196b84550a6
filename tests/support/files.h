// Files for tests: a temporary directory per test, and whole-file reads, writes and edits.
#pragma once

#include <stdlib.h>

#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <stdexcept>
#include <string>
#include <string_view>

#include <gtest/gtest.h>

namespace station::test_support {

// A new directory <prefix>_XXXXXX under GoogleTest's temporary directory (mkdtemp, so that
// parallel test processes never share one), removed with its contents at scope exit. If the
// running test has failed by then, it is kept and its path printed, so that the files a failing
// test left (a daemon's log, a written calibration) can be read. Without a prefix it is named for
// the running test (cut to 48 characters, so that a control socket's path inside fits sun_path).
class TempDir {
 public:
  explicit TempDir(std::string_view prefix = {}) {
    std::string name(prefix);
    if (name.empty()) {
      const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
      name = info ? std::string(info->test_suite_name()) + "." + info->name() : "test";
      if (name.size() > 48) name.resize(48);
    }
    std::string pattern =
        (std::filesystem::path(::testing::TempDir()) / (name + "_XXXXXX")).string();
    if (::mkdtemp(pattern.data()) == nullptr) {
      throw std::runtime_error("cannot create a temporary directory " + pattern);
    }
    path_ = pattern;
  }
  ~TempDir() {
    const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
    if (info && info->result()->Failed()) {
      std::printf("[ scratch  ] kept %s\n", path_.c_str());
      return;
    }
    std::error_code ec;
    std::filesystem::remove_all(path_, ec);
  }
  TempDir(const TempDir&) = delete;
  TempDir& operator=(const TempDir&) = delete;

  const std::filesystem::path& path() const { return path_; }
  // The path of `name` inside the directory.
  std::string file(std::string_view name) const { return (path_ / name).string(); }

 private:
  std::filesystem::path path_;
};

// The whole file as bytes; "" if it cannot be read.
inline std::string read_text(const std::filesystem::path& path) {
  std::ifstream in(path, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(in), {});
}

// Replaces the file's contents with `text`; fails the test if it cannot.
inline void write_text(const std::filesystem::path& path, std::string_view text) {
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  out.write(text.data(), static_cast<std::streamsize>(text.size()));
  out.close();
  EXPECT_TRUE(out) << "cannot write " << path;
}

// `text` with the first occurrence of `from` replaced by `to`; fails the test if it is absent.
inline std::string replace_first(std::string text, std::string_view from, std::string_view to) {
  const auto pos = text.find(from);
  EXPECT_NE(pos, std::string::npos) << "'" << from << "' not in the text";
  if (pos != std::string::npos) text.replace(pos, from.size(), to);
  return text;
}

}  // namespace station::test_support
