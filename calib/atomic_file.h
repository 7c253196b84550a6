// Atomic replacement of a file: a temporary beside it, fsync, optional backup, rename, dir fsync.
#pragma once

#include <sys/types.h>

#include <functional>
#include <string>
#include <string_view>

namespace station::calib {

struct AtomicWriteOptions {
  // Keep the file being replaced as `<path>.bak` (a hard link, or a copy where links fail).
  bool keep_backup = false;
  // Mode of a file that did not exist yet, before the umask; a replaced file keeps its mode.
  mode_t new_file_mode = 0666;
  // Names the file in messages: "cannot save <what> <path>: ...".
  std::string what = "file";
};

// Fills the temporary file through its descriptor; report a failure by throwing (write_all's
// std::system_error is turned into a message that names the file).
using FileWriter = std::function<void(int fd)>;

// Replaces `path` so that a reader, a crash or a power failure sees the old file or the new one,
// never a mix: the bytes go to a new `<path>.tmp.<pid>.<n>` (O_EXCL) in the same directory, which
// is fsynced, the old file is kept as `<path>.bak` if asked, the temporary is renamed over `path`
// and the directory is fsynced. Temporaries left by writers that have died (their pid is gone)
// are removed first. `path` may not exist yet, but if it exists it must be a regular file.
// Throws CalibError naming the path and the failed step; the old file is then untouched and the
// temporary removed (except when only the final directory sync fails: the new file is in place).
void write_file_atomically(const std::string& path, std::string_view bytes,
                           const AtomicWriteOptions& options = {});
void write_file_atomically(const std::string& path, const FileWriter& writer,
                           const AtomicWriteOptions& options = {});

// Writes every byte, retrying short writes and EINTR; throws std::system_error on failure.
void write_all(int fd, std::string_view bytes);

}  // namespace station::calib
