// Checks and limited reads of the files a user names: regular files only, sizes bounded.
#include "calib/input_file.h"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <filesystem>
#include <string_view>
#include <system_error>
#include <utility>

#include "calib/error.h"

namespace station::calib {

namespace {

std::string errno_text(int err) { return std::error_code(err, std::generic_category()).message(); }

std::string named(const std::string& path, const std::string& what) {
  return what + " '" + path + "'";
}

// What a non-regular file is, for messages.
std::string kind_of(mode_t mode) {
  if (S_ISDIR(mode)) return "a directory";
  if (S_ISFIFO(mode)) return "a FIFO";
  if (S_ISCHR(mode)) return "a character device";
  if (S_ISBLK(mode)) return "a block device";
  if (S_ISSOCK(mode)) return "a socket";
  return "not a regular file";
}

[[noreturn]] void fail_kind(const std::string& path, const std::string& what, mode_t mode) {
  if (S_ISDIR(mode)) {
    throw CalibError(named(path, what) + " is a directory, not a file; give the file in it");
  }
  throw CalibError(named(path, what) + " is " + kind_of(mode) +
                   ", not a regular file; give a regular file");
}

// Closes the descriptor on every path out of read_file_limited.
class Fd {
 public:
  explicit Fd(int fd) : fd_(fd) {}
  Fd(const Fd&) = delete;
  Fd& operator=(const Fd&) = delete;
  ~Fd() {
    if (fd_ >= 0) ::close(fd_);
  }
  int get() const { return fd_; }

 private:
  int fd_;
};

std::string too_large(const std::string& path, const std::string& what, std::uint64_t size,
                      std::size_t max_bytes, bool at_least) {
  return named(path, what) + " is " + (at_least ? "more than " : "") + std::to_string(size) +
         " bytes, more than the limit of " + std::to_string(max_bytes) + " bytes for a " + what +
         "; check that this is the right file";
}

}  // namespace

void require_regular_file(const std::string& path, const std::string& what) {
  if (path.empty()) throw CalibError(what + ": no path given; give the path of the file");
  struct stat st {};
  if (::stat(path.c_str(), &st) != 0) {
    const int err = errno;
    if (err == ENOENT || err == ENOTDIR) {
      throw CalibError(named(path, what) + " does not exist; check the path");
    }
    throw CalibError(named(path, what) + " cannot be examined (" + errno_text(err) +
                     "); check the path and the permissions of its directories");
  }
  if (!S_ISREG(st.st_mode)) fail_kind(path, what, st.st_mode);
}

std::string read_file_limited(const std::string& path, const std::string& what,
                              std::size_t max_bytes) {
  require_regular_file(path, what);
  struct stat st {};
  if (::stat(path.c_str(), &st) == 0 && static_cast<std::uint64_t>(st.st_size) > max_bytes) {
    throw CalibError(
        too_large(path, what, static_cast<std::uint64_t>(st.st_size), max_bytes, false));
  }
  // O_NONBLOCK: should the path have become a FIFO since the check, open() must not wait for a
  // writer; fstat below then refuses it.
  Fd fd(::open(path.c_str(), O_RDONLY | O_CLOEXEC | O_NONBLOCK | O_NOCTTY));
  if (fd.get() < 0) {
    const int err = errno;
    if (err == ENOENT) throw CalibError(named(path, what) + " does not exist; check the path");
    throw CalibError(named(path, what) + " cannot be opened (" + errno_text(err) +
                     "); check the file's permissions");
  }
  if (::fstat(fd.get(), &st) != 0) {
    throw CalibError(named(path, what) + " cannot be examined (" + errno_text(errno) +
                     "); check the file");
  }
  if (!S_ISREG(st.st_mode)) fail_kind(path, what, st.st_mode);
  if (static_cast<std::uint64_t>(st.st_size) > max_bytes) {
    throw CalibError(
        too_large(path, what, static_cast<std::uint64_t>(st.st_size), max_bytes, false));
  }
  // Regular files ignore O_NONBLOCK; clear it anyway so that reads behave as usual.
  const int flags = ::fcntl(fd.get(), F_GETFL);
  if (flags >= 0) ::fcntl(fd.get(), F_SETFL, flags & ~O_NONBLOCK);

  std::string text;
  text.reserve(static_cast<std::size_t>(st.st_size));
  char buf[1 << 16];
  for (;;) {
    const ssize_t n = ::read(fd.get(), buf, sizeof buf);
    if (n < 0) {
      if (errno == EINTR) continue;
      throw CalibError(named(path, what) + " cannot be read (" + errno_text(errno) +
                       "); check the file and the disk");
    }
    if (n == 0) break;
    text.append(buf, static_cast<std::size_t>(n));
    // A file that grows while it is read (or a size that lied, as in /proc) stops here.
    if (text.size() > max_bytes)
      throw CalibError(too_large(path, what, max_bytes, max_bytes, true));
  }
  return text;
}

std::string binary_content_kind(const std::string& bytes) {
  const auto starts = [&](std::string_view magic) {
    return std::string_view(bytes).substr(0, magic.size()) == magic;
  };
  if (starts("\x89PNG\r\n\x1a\n")) return "a PNG image";
  if (starts("\xff\xd8\xff")) return "a JPEG image";
  if (starts("II*") || starts(std::string_view("MM\0*", 4))) return "a TIFF image";
  if (bytes.size() >= 3 && bytes[0] == 'P' && bytes[1] >= '1' && bytes[1] <= '6' &&
      std::strchr(" \t\r\n", bytes[2]) != nullptr && bytes[2] != '\0') {
    return "a PNM image";
  }
  if (starts("\x7f"
             "ELF"))
    return "a program";
  if (bytes.find('\0') != std::string::npos) return "a binary file";
  return {};
}

namespace {

// The form two paths are compared in when one does not exist: symbolic links of the part that
// exists resolved, "." and ".." removed; the absolute lexical form if even that fails.
std::filesystem::path comparable(const std::string& p) {
  std::error_code ec;
  std::filesystem::path c = std::filesystem::weakly_canonical(p, ec);
  if (ec || c.empty()) c = std::filesystem::absolute(p, ec).lexically_normal();
  return c;
}

}  // namespace

bool same_file(const std::string& a, const std::string& b) {
  std::error_code ea, eb;
  if (std::filesystem::exists(a, ea) && std::filesystem::exists(b, eb)) {
    std::error_code ec;
    const bool same = std::filesystem::equivalent(a, b, ec);
    if (!ec) return same;
  }
  return comparable(a) == comparable(b);
}

}  // namespace station::calib
