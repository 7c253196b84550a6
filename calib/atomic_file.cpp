// Atomic file replacement with POSIX calls: O_EXCL temporary, fsync, link backup, rename.
#include "calib/atomic_file.h"

#include <fcntl.h>
#include <signal.h>
#include <sys/stat.h>
#include <unistd.h>

#include <atomic>
#include <cerrno>
#include <charconv>
#include <filesystem>
#include <system_error>
#include <utility>

#include "calib/error.h"

namespace station::calib {

namespace {

std::string errno_text(int err) { return std::error_code(err, std::generic_category()).message(); }

// Closes the descriptor on every path out of a function.
class Fd {
 public:
  explicit Fd(int fd = -1) : fd_(fd) {}
  Fd(const Fd&) = delete;
  Fd& operator=(const Fd&) = delete;
  ~Fd() { close(); }
  int get() const { return fd_; }
  void reset(int fd) {
    close();
    fd_ = fd;
  }
  // Returns 0 or the errno of close(), which can report a failed delayed write.
  int close() {
    const int fd = std::exchange(fd_, -1);
    return fd >= 0 && ::close(fd) != 0 ? errno : 0;
  }

 private:
  int fd_;
};

// Returns 0 or an errno.
int write_bytes(int fd, const char* data, std::size_t size) {
  while (size > 0) {
    const ssize_t n = ::write(fd, data, size);
    if (n < 0) {
      if (errno == EINTR) continue;
      return errno;
    }
    data += n;
    size -= static_cast<std::size_t>(n);
  }
  return 0;
}

// Copies a file for the backup where a hard link is not possible. Returns 0 or an errno; a partial
// copy is removed.
int copy_file(const std::string& from, const std::string& to, mode_t mode) {
  Fd in(::open(from.c_str(), O_RDONLY | O_CLOEXEC));
  if (in.get() < 0) return errno;
  Fd out(::open(to.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, mode));
  if (out.get() < 0) return errno;
  int err = 0;
  char buf[1 << 16];
  while (err == 0) {
    const ssize_t n = ::read(in.get(), buf, sizeof(buf));
    if (n < 0) {
      if (errno == EINTR) continue;
      err = errno;
    } else if (n == 0) {
      break;
    } else {
      err = write_bytes(out.get(), buf, static_cast<std::size_t>(n));
    }
  }
  if (err == 0 && ::fsync(out.get()) != 0) err = errno;
  if (const int close_err = out.close(); err == 0) err = close_err;
  if (err != 0) ::unlink(to.c_str());
  return err;
}

class SaveFailure {
 public:
  SaveFailure(const std::string& path, const AtomicWriteOptions& o)
      : head_("cannot save " + o.what + " " + path + ": ") {}

  [[noreturn]] void fail(const std::string& step, int err) const {
    throw CalibError(head_ + step + ": " + errno_text(err) +
                     "; the previous file, if any, is unchanged; check that the directory exists "
                     "and is writable and that the disk is not full");
  }
  [[noreturn]] void fail(const std::string& problem) const { throw CalibError(head_ + problem); }

 private:
  std::string head_;
};

// Removes `<name>.tmp.<pid>[.<n>]` files of `path` whose writer process no longer exists, so that
// a writer killed between create and rename leaves no litter after the next save. Best effort: a
// file that cannot be listed or removed is left alone, since the save does not depend on it.
void remove_stale_temporaries(const std::filesystem::path& path) {
  namespace fs = std::filesystem;
  const std::string prefix = path.filename().string() + ".tmp.";
  const fs::path dir = path.has_parent_path() ? path.parent_path() : fs::path(".");
  std::error_code ec;
  for (fs::directory_iterator it(dir, ec), end; !ec && it != end; it.increment(ec)) {
    const std::string name = it->path().filename().string();
    if (name.compare(0, prefix.size(), prefix) != 0) continue;
    const char* first = name.data() + prefix.size();
    const char* last = name.data() + name.size();
    pid_t pid = 0;
    const auto [rest, parse_err] = std::from_chars(first, last, pid);
    if (parse_err != std::errc() || pid <= 0) continue;
    const bool numbered = rest != last;  // this code's names carry a per-process counter
    if (numbered) {
      unsigned long n = 0;
      if (*rest != '.') continue;
      const char* end = std::from_chars(rest + 1, last, n).ptr;
      if (end == rest + 1 || (end != last && std::string_view(end, last - end) != ".bak")) continue;
    }
    bool dead = false;
    if (pid == ::getpid()) {
      // Another thread of ours may be writing a numbered one; an unnumbered one is from an older
      // writer that had our pid.
      dead = !numbered;
    } else {
      dead = ::kill(pid, 0) != 0 && errno == ESRCH;
    }
    if (dead) ::unlink(it->path().c_str());
  }
}

// The temporary file beside the target; removed unless it was renamed into place.
class TempFile {
 public:
  TempFile() = default;
  TempFile(const TempFile&) = delete;
  TempFile& operator=(const TempFile&) = delete;
  ~TempFile() {
    fd_.close();
    if (!path_.empty() && !committed_) ::unlink(path_.c_str());
  }
  // Returns 0 or an errno.
  int create(const std::string& target, mode_t mode) {
    static std::atomic<unsigned long> counter{0};
    const std::string base = target + ".tmp." + std::to_string(::getpid()) + ".";
    for (;;) {
      std::string candidate = base + std::to_string(counter.fetch_add(1));
      const int fd = ::open(candidate.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, mode);
      if (fd < 0 && errno == EEXIST) continue;  // left by an earlier process with our pid
      if (fd < 0) return errno;
      fd_.reset(fd);
      path_ = std::move(candidate);
      return 0;
    }
  }
  int fd() const { return fd_.get(); }
  int close() { return fd_.close(); }
  const std::string& path() const { return path_; }
  void commit() { committed_ = true; }

 private:
  std::string path_;
  Fd fd_;
  bool committed_ = false;
};

}  // namespace

void write_all(int fd, std::string_view bytes) {
  if (const int err = write_bytes(fd, bytes.data(), bytes.size()); err != 0) {
    throw std::system_error(err, std::generic_category(), "write");
  }
}

void write_file_atomically(const std::string& path, std::string_view bytes,
                           const AtomicWriteOptions& options) {
  write_file_atomically(
      path, [bytes](int fd) { write_all(fd, bytes); }, options);
}

void write_file_atomically(const std::string& path, const FileWriter& writer,
                           const AtomicWriteOptions& options) {
  const SaveFailure failure(path, options);
  // The existing file, if any: it must be a regular file (renaming over a symbolic link would
  // replace the link, not what it points to), and the new file keeps its permissions.
  struct stat old {};
  bool exists = false;
  if (::lstat(path.c_str(), &old) == 0) {
    if (!S_ISREG(old.st_mode)) {
      failure.fail(
          "it exists and is not a regular file (a directory or a symbolic link); pass the path "
          "of a regular file");
    }
    exists = true;
  } else if (errno != ENOENT) {
    failure.fail("cannot inspect it", errno);
  }

  remove_stale_temporaries(path);
  TempFile tmp;
  if (const int err = tmp.create(path, options.new_file_mode); err != 0) {
    failure.fail("cannot create a temporary file " + path + ".tmp.*", err);
  }
  if (exists && ::fchmod(tmp.fd(), old.st_mode & 07777) != 0) {
    failure.fail("cannot set the permissions of " + tmp.path(), errno);
  }
  try {
    writer(tmp.fd());
  } catch (const std::system_error& e) {
    failure.fail("cannot write " + tmp.path(), e.code().value());
  }
  if (::fsync(tmp.fd()) != 0) failure.fail("cannot sync " + tmp.path(), errno);
  if (const int err = tmp.close(); err != 0) failure.fail("cannot close " + tmp.path(), err);

  if (exists && options.keep_backup) {
    // A hard link keeps the previous file under .bak without copying, and without a moment in
    // which `path` is missing,
    // and the link is renamed over the old backup, so that .bak too is always a whole file.
    const std::string bak = path + ".bak";
    const std::string bak_tmp = tmp.path() + ".bak";
    if (::link(path.c_str(), bak_tmp.c_str()) != 0) {
      const int err = errno;
      if (err != EXDEV && err != EPERM && err != ENOTSUP) {
        failure.fail("cannot keep the previous file as " + bak, err);
      }
      if (const int copy_err = copy_file(path, bak_tmp, old.st_mode & 07777); copy_err != 0) {
        failure.fail("cannot copy the previous file to " + bak, copy_err);
      }
    }
    if (::rename(bak_tmp.c_str(), bak.c_str()) != 0) {
      const int err = errno;
      ::unlink(bak_tmp.c_str());
      failure.fail("cannot keep the previous file as " + bak, err);
    }
  }
  if (::rename(tmp.path().c_str(), path.c_str()) != 0) {
    failure.fail("cannot rename " + tmp.path() + " over it", errno);
  }
  tmp.commit();

  // The rename is durable only once the directory entry is on disk.
  std::string dir = std::filesystem::path(path).parent_path().string();
  if (dir.empty()) dir = ".";
  Fd dir_fd(::open(dir.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC));
  int err = dir_fd.get() < 0 ? errno : 0;
  // Some file systems cannot sync a directory (EINVAL); the rename is then as durable as it gets.
  if (err == 0 && ::fsync(dir_fd.get()) != 0 && errno != EINVAL) err = errno;
  if (err != 0) {
    throw CalibError(
        options.what + " " + path + " was written, but its directory " + dir +
        " could not be synced: " + errno_text(err) +
        "; the new file may be lost on a power failure, check the disk and save again");
  }
}

}  // namespace station::calib
