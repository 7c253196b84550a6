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

// The file targets' shape: the input is written to `name` and loaded; a refusal with the
// project's `Error` is the expected outcome for most inputs. What the loader accepts the writer
// must write and the loader read back, the same by `same(first, again)`; otherwise the target
// fails, saying what of the `what` ("calibration file") went wrong. Any other exception escapes
// to libFuzzer as a crash.
template <class Error, class Load, class Save, class Same>
int load_save_load(std::string_view name, const std::uint8_t* data, std::size_t size,
                   const char* what, Load load, Save save, Same same) {
  const std::string path = write_input(name, data, size);
  decltype(load(path)) first;
  try {
    first = load(path);
  } catch (const Error&) {
    return 0;
  }
  const std::string copy = scratch().file("resaved-" + std::string(name));
  try {
    save(copy, first);
    if (!same(first, load(copy))) {
      fail(std::string("a ") + what + " does not read back the same after saving it");
    }
  } catch (const Error& e) {
    fail(std::string("an accepted ") + what + ", saved again, is refused: " + e.what());
  }
  return 0;
}

}  // namespace station::fuzz
