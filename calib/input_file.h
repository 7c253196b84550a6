// Checks and limited reads of the files a user names: regular files only, sizes bounded.
#pragma once

#include <cstddef>
#include <string>

namespace station::calib {

// Throws CalibError unless `path` names a regular file (following symlinks). It is checked with
// stat() before any open, so that a FIFO is never opened and nothing blocks:
//   missing:   "<what> '<path>' does not exist; check the path"
//   directory: "<what> '<path>' is a directory, not a file; give the file in it"
//   FIFO, device, socket: "<what> '<path>' is a FIFO (a character device, a socket...), not a
//              regular file; give a regular file"
// `what` names the file's role ("calibration file", "target file", ...).
void require_regular_file(const std::string& path, const std::string& what);

// require_regular_file, then reads the file whole. A file larger than `max_bytes` is refused before
// it is read: "<what> '<path>' is N bytes, more than the limit of M; ...". The size is checked
// again with fstat on the opened descriptor, so that a file swapped for a FIFO (or grown) between
// the two checks is caught, and the read stops at max_bytes + 1 whatever the file claims.
std::string read_file_limited(const std::string& path, const std::string& what,
                              std::size_t max_bytes);

// What a file that is not text looks like, from its first bytes: "a PNG image", "a JPEG image",
// "a TIFF image", "a PNM image", "a program", "a binary file" (a NUL byte); empty for text. For
// messages such as "is not a calibration file (it looks like a PNG image)".
std::string binary_content_kind(const std::string& bytes);

// Whether two paths name one file: by identity (device and inode) where both exist, so that links
// count, else by their resolved forms, so that an output that does not exist yet is compared too.
bool same_file(const std::string& a, const std::string& b);

}  // namespace station::calib
