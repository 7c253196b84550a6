// The target file: a calib::Target as YAML through cv::FileStorage (docs/calibration.md).
#pragma once

#include <cstddef>
#include <optional>
#include <string>
#include <string_view>

#include "calib/target.h"

namespace station::calib {

// File layout (every field required; dot_diameter_mm only for dots):
//   id: paper-two-plane-dots
//   feature: dots                 # or corners
//   dot_diameter_mm: 8.
//   planes:
//     - { name: floor, origin: [0., 0., 0.], axis_u: [0., 1., 0.], axis_v: [1., 0., 0.],
//         rows: 6, columns: 10, pitch_mm: 20., first_offset_mm: [30., 20.] }
// Grid point (r, c) of a plane lies at origin + (first_offset_u + c pitch) axis_u
// + (first_offset_v + r pitch) axis_v (calib::grid_point).
//
// `dots`: the grid points are the centres of filled circles of dot_diameter_mm.
// `corners`: the grid points are the inner corners of a checkerboard. The square whose lower-left
// corner (smallest u and v, in the plane's (u, v)) is grid point (r, c) is black when (r + c) is
// even and white otherwise; the squares run from one square before the first grid point to one
// square past the last one on every side, so there are (rows + 1) x (columns + 1) squares and
// every grid point is an inner corner. (The simulator surrounds the squares with a white border
// half a pitch wide, see docs/simulator.md.)

std::string_view to_string(TargetFeature feature);
// Parses "dots" or "corners"; nullopt for anything else.
std::optional<TargetFeature> parse_target_feature(std::string_view name);

// Limits of a target file (docs/calibration.md), far beyond any real target, so that a wrong or
// hand-mangled file is refused with its numbers instead of exhausting memory or overflowing:
inline constexpr std::size_t kMaxTargetFileBytes = 1u << 20;  // 1 MiB
inline constexpr int kMaxGridSide = 1000;                     // rows, columns of one plane
inline constexpr int kMaxTargetPoints = 100000;               // over all planes
inline constexpr double kMaxPitchMm = 1000.0;                 // pitch_mm in (0, 1 m]
inline constexpr double kMaxTargetCoordinateMm = 1e6;         // |origin|, |first_offset_mm| entries
// Two grid points closer than this (mm) are the same point: a plane given twice.
inline constexpr double kCoincidentPointMm = 1e-3;

// Tolerance of the unit-length and perpendicularity checks of the plane axes. Target coordinates
// are ground truth for a calibration, so the file must give them to more digits than this.
inline constexpr double kTargetAxisTolerance = 1e-6;

// Checks what load_target checks, for a target built in code. `where` names the source in the
// messages (a path, or "target"). Throws CalibError naming the field.
void validate_target(const Target& target, const std::string& where);

// Validates, then writes the file. Throws CalibError naming the path if it cannot be written.
void save_target(const std::string& path, const Target& target);

// Reads and validates every field. Throws CalibError naming the file and the field for a missing
// file or one that is not a regular file (a directory, a FIFO), a file over kMaxTargetFileBytes,
// an empty file, bad YAML, a key given twice, a missing field, a wrong type or size, an integer
// out of range, a non-finite number, axes that are not unit or not perpendicular, rows or columns
// outside [1, kMaxGridSide], more than kMaxTargetPoints points, a pitch outside (0, kMaxPitchMm],
// coordinates beyond kMaxTargetCoordinateMm, two planes with a common point (a plane given
// twice), or (dots) a diameter that is not in (0, pitch).
Target load_target(const std::string& path);

}  // namespace station::calib
