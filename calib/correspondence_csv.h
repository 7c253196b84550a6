// CSV files of 3D-2D correspondences (for calibration) and of stereo pixel pairs (to triangulate).
#pragma once

#include <cstddef>
#include <istream>
#include <string>
#include <vector>

#include "calib/dlt.h"

namespace station::calib {

// Correspondences of target points to pixels in one camera or in a stereo pair.
//
// Layouts (one row per target point, comma separated, header line optional):
//   X,Y,Z,u,v               one camera, named "camera"
//   X,Y,Z,uL,vL,uR,vR       a stereo pair, "left" and "right"
// X, Y, Z in target coordinates (mm); u, v in distorted pixels. Blank lines, lines starting with
// '#', spaces around fields and CRLF line ends are accepted. A header, if present, must name the
// columns of one layout (case-insensitive).
//
// Limits, so that a wrong file (a log, /dev/zero, an image) is refused instead of filling memory:
// a file of at most kMaxCsvFileBytes, lines of at most kMaxCsvLineBytes, and values within
// +-kMaxCsvCoordinate (mm for X, Y, Z; px for u, v: no target or image is a kilometre or a
// million pixels across).
inline constexpr std::size_t kMaxCsvFileBytes = std::size_t{64} << 20;  // 64 MiB
inline constexpr std::size_t kMaxCsvLineBytes = 4096;
inline constexpr double kMaxCsvCoordinate = 1e6;

struct Correspondences {
  std::string source;                     // the file name used in messages
  std::vector<std::string> camera_names;  // {"camera"} or {"left", "right"}
  Point3List world;
  std::vector<Point2List> image;  // image[k][i]: pixel of point i in camera k
  // The file line of each point, so that reports can point at the row behind a point index.
  std::vector<int> line_numbers;

  bool stereo() const { return image.size() == 2; }
};

// Pixel pairs to triangulate: one row `uL,vL,uR,vR` per point, with the same rules as above.
struct PixelPairs {
  std::string source;
  Point2List left;
  Point2List right;
  std::vector<int> line_numbers;
};

// Read a file; throw CalibError naming the file, the line and the fix for a missing or
// unreadable file, one that is not a regular file (a directory, a FIFO, a device), a file or a
// line over its limit, a bad header, a wrong column count, a field that is not a finite number or
// is beyond kMaxCsvCoordinate, or a file without data rows.
Correspondences read_correspondence_csv(const std::string& path);
PixelPairs read_pixel_pairs_csv(const std::string& path);

// The same from a stream; `source` names the input in messages.
Correspondences parse_correspondence_csv(std::istream& in, const std::string& source);
PixelPairs parse_pixel_pairs_csv(std::istream& in, const std::string& source);

}  // namespace station::calib
