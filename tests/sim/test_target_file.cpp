// The target file: round trip of the paper's targets, and every error a hand-edited file can have.
#include <string>

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include "calib/error.h"
#include "calib/target_file.h"
#include "tests/support/files.h"

namespace station::calib {
namespace {

using test_support::TempDir;
using ::testing::AllOf;
using ::testing::HasSubstr;

// A target file as a person would write it (flow style, integers where reals are expected).
const char* const kHandWritten = R"(%YAML:1.0
---
id: bench-target
feature: dots
dot_diameter_mm: 8
planes:
  - { name: floor, origin: [0, 0, 0], axis_u: [0, 1, 0], axis_v: [1, 0, 0],
      rows: 6, columns: 10, pitch_mm: 20, first_offset_mm: [30, 20] }
  - { name: wall, origin: [0, 0, 0], axis_u: [0, 1, 0], axis_v: [0, 0, 1],
      rows: 6, columns: 10, pitch_mm: 20, first_offset_mm: [30, 30] }
)";

void expect_same(const Target& a, const Target& b) {
  EXPECT_EQ(a.id, b.id);
  EXPECT_EQ(a.feature, b.feature);
  EXPECT_EQ(a.dot_diameter_mm, b.dot_diameter_mm);
  ASSERT_EQ(a.planes.size(), b.planes.size());
  for (size_t i = 0; i < a.planes.size(); ++i) {
    const TargetPlane& p = a.planes[i];
    const TargetPlane& q = b.planes[i];
    EXPECT_EQ(p.name, q.name);
    EXPECT_EQ(p.origin, q.origin);
    EXPECT_EQ(p.axis_u, q.axis_u);
    EXPECT_EQ(p.axis_v, q.axis_v);
    EXPECT_EQ(p.rows, q.rows);
    EXPECT_EQ(p.columns, q.columns);
    EXPECT_EQ(p.pitch_mm, q.pitch_mm);
    EXPECT_EQ(p.first_offset_mm, q.first_offset_mm);
  }
  EXPECT_EQ(a.points(), b.points());
}

TEST(TargetFile, PaperTargetsRoundTripExactly) {
  const TempDir dir("target-roundtrip");
  for (const TargetFeature f : {TargetFeature::kDots, TargetFeature::kCorners}) {
    Target t = paper_target(f);
    // Coordinates that need all 17 digits.
    t.planes[0].origin = {0.1, 1.0 / 3.0, -2.0 / 7.0};
    const std::string path = dir.file(std::string(to_string(f)) + ".yaml");
    save_target(path, t);
    expect_same(load_target(path), t);
    EXPECT_EQ(load_target(path).point_count(), 120);
    const std::string text = test_support::read_text(path);
    EXPECT_EQ(text.find("dot_diameter_mm") != std::string::npos, f == TargetFeature::kDots);
  }
}

TEST(TargetFile, ReadsHandWrittenFlowStyle) {
  const TempDir dir("target-hand");
  const std::string path = dir.file("t.yaml");
  test_support::write_text(path, kHandWritten);
  const Target t = load_target(path);
  EXPECT_EQ(t.id, "bench-target");
  EXPECT_EQ(t.planes[1].name, "wall");
  EXPECT_EQ(t.planes[1].first_offset_mm, Eigen::Vector2d(30, 30));
  EXPECT_DOUBLE_EQ(t.dot_diameter_mm, 8.0);
}

// Writes kHandWritten with one edit and expects load_target to fail naming the file and field.
void expect_error(const std::string& from, const std::string& to, const std::string& field,
                  const std::string& problem) {
  const TempDir dir("target-error");
  const std::string path = dir.file("bad.yaml");
  test_support::write_text(path, test_support::replace_first(kHandWritten, from, to));
  try {
    load_target(path);
    ADD_FAILURE() << "no error for " << field << " (" << to << ")";
  } catch (const CalibError& e) {
    EXPECT_THAT(e.what(), AllOf(HasSubstr(path), HasSubstr(field), HasSubstr(problem)));
  }
}

TEST(TargetFile, ErrorsNameTheFileAndTheField) {
  expect_error("id: bench-target\n", "", "id", "missing");
  expect_error("feature: dots", "feature: rings", "feature", "not dots or corners");
  expect_error("dot_diameter_mm: 8", "dot_diameter_mm: 20", "dot_diameter_mm", "smaller than");
  expect_error("dot_diameter_mm: 8", "dot_diameter_mm: .nan", "dot_diameter_mm", "finite");
  expect_error("dot_diameter_mm: 8", "dot_diameter_mm: eight", "dot_diameter_mm", "not a number");
  expect_error("planes:", "plates:", "planes", "missing");
  expect_error("rows: 6, columns: 10, pitch_mm: 20, first_offset_mm: [30, 30]",
               "rows: 6, columns: 10, first_offset_mm: [30, 30]", "planes[1].pitch_mm", "missing");
  expect_error("rows: 6", "rows: 6.5", "planes[0].rows", "not an integer");
  expect_error("rows: 6", "rows: 0", "planes[0].rows", "at least 1");
  expect_error("columns: 10", "columns: -2", "planes[0].columns", "at least 1");
  expect_error("pitch_mm: 20", "pitch_mm: 0", "planes[0].pitch_mm", "positive");
  expect_error("pitch_mm: 20", "pitch_mm: -20", "planes[0].pitch_mm", "positive");
  expect_error("pitch_mm: 20", "pitch_mm: .inf", "planes[0].pitch_mm", "finite");
  expect_error("axis_u: [0, 1, 0]", "axis_u: [0, 1.01, 0]", "planes[0].axis_u", "unit");
  expect_error("axis_v: [1, 0, 0]", "axis_v: [0.6, 0.8, 0]", "planes[0].axis_v", "perpendicular");
  expect_error("origin: [0, 0, 0]", "origin: [0, 0]", "planes[0].origin", "3 numbers");
  expect_error("origin: [0, 0, 0]", "origin: [0, zero, 0]", "planes[0].origin[1]", "not a number");
  expect_error("first_offset_mm: [30, 20]", "first_offset_mm: 30", "planes[0].first_offset_mm",
               "2 numbers");
  expect_error("name: wall", "name: floor", "planes[1].name", "used twice");
}

TEST(TargetFile, FileErrors) {
  const TempDir dir("target-file-errors");
  EXPECT_THROW(load_target(dir.file("absent.yaml")), CalibError);
  const std::string bad = dir.file("bad.yaml");
  test_support::write_text(bad, "%YAML:1.0\n---\nid: [unclosed\n");
  try {
    load_target(bad);
    ADD_FAILURE() << "bad YAML accepted";
  } catch (const CalibError& e) {
    EXPECT_THAT(e.what(), HasSubstr(bad));
  }
  Target t = paper_target();
  t.planes[0].pitch_mm = 0.0;
  EXPECT_THROW(save_target(dir.file("zero-pitch.yaml"), t), CalibError);
  EXPECT_THROW(save_target(dir.file("no-such-dir/t.yaml"), paper_target()), CalibError);
}

}  // namespace
}  // namespace station::calib
