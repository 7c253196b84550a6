// What the fuzz targets share: the input as a file for the loaders that take a path, and a
// verdict on an exception that escapes the project's documented errors.
#pragma once

#include <stdlib.h>
#include <unistd.h>

#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <string>
#include <string_view>

namespace station::fuzz {

// A directory of this process's own under $TMPDIR (or /tmp), removed at exit. libFuzzer runs one
// input at a time in a process (-jobs and -fork start more processes), so one directory a process
// holds every file the target writes.
class ScratchDir {
 public:
  ScratchDir() {
    const char* tmp = std::getenv("TMPDIR");
    std::string pattern = std::string(tmp && *tmp ? tmp : "/tmp") + "/station-fuzz-XXXXXX";
    if (::mkdtemp(pattern.data()) == nullptr) {
      std::perror("station fuzz: mkdtemp under $TMPDIR");
      std::abort();
    }
    path_ = pattern;
  }
  ~ScratchDir() {
    std::error_code ec;
    std::filesystem::remove_all(path_, ec);
  }
  ScratchDir(const ScratchDir&) = delete;
  ScratchDir& operator=(const ScratchDir&) = delete;

  // `name` inside the directory.
  std::string file(std::string_view name) const { return path_ + "/" + std::string(name); }

 private:
  std::string path_;
};

inline ScratchDir& scratch() {
  static ScratchDir dir;
  return dir;
}

// Writes the bytes to `name` in the scratch directory and returns its path. The name keeps the
// extension that the loader expects (cv::FileStorage picks its parser by the extension).
inline std::string write_input(std::string_view name, const std::uint8_t* data, std::size_t size) {
  const std::string path = scratch().file(name);
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  out.write(reinterpret_cast<const char*>(data), static_cast<std::streamsize>(size));
  out.close();
  if (!out) {
    std::fprintf(stderr, "station fuzz: cannot write %s\n", path.c_str());
    std::abort();
  }
  return path;
}

// A property of the code under test that does not hold: printed, then abort(), which libFuzzer
// reports as a crash with the input saved.
[[noreturn]] inline void fail(const std::string& what) {
  std::fprintf(stderr, "station fuzz: property violated: %s\n", what.c_str());
  std::fflush(stderr);
  std::abort();
}

}  // namespace station::fuzz
