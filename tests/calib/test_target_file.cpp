// Target file limits: grid sizes, pitch, coordinates, duplicated planes and keys, file kinds.
#include "calib/target_file.h"

#include <sys/stat.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <limits>
#include <string>

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include "calib/error.h"
#include "calib/target.h"
#include "tests/support/files.h"

namespace station::calib {
namespace {

namespace fs = std::filesystem;
using ::testing::HasSubstr;

// The paper's dot target, as a person would write it.
const char* const kTarget = R"(%YAML:1.0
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

std::string replaced(std::string text, const std::string& from, const std::string& to) {
  const auto pos = text.find(from);
  EXPECT_NE(pos, std::string::npos) << from;
  if (pos != std::string::npos) text.replace(pos, from.size(), to);
  return text;
}

class TargetFileTest : public ::testing::Test {
 protected:
  std::string file(const std::string& name) const { return dir_.file(name); }
  std::string write(const std::string& text) const {
    const std::string path = file("target.yaml");
    std::ofstream(path, std::ios::binary) << text;
    return path;
  }
  // The error of loading `path`; SIGALRM ends a load blocked on a FIFO, failing the test.
  static std::string error_loading(const std::string& path) {
    ::alarm(60);
    std::string message;
    try {
      load_target(path);
      ADD_FAILURE() << "loaded " << path;
    } catch (const CalibError& e) {
      message = e.what();
    }
    ::alarm(0);
    return message;
  }
  std::string error_for(const std::string& text) const { return error_loading(write(text)); }

  test_support::TempDir dir_{"target-file"};
};

TEST_F(TargetFileTest, TheHandWrittenTargetLoads) {
  EXPECT_EQ(load_target(write(kTarget)).point_count(), 120);
}

// OpenCV's FileStorage operator<< reads a string starting with '[', '{', ']' or '}' as the start or
// end of a structure: a target whose id or plane name starts so loaded but could not be saved
// (found by fuzz_target_file; the input is fuzz/corpus/target_file/id-starts-with-bracket.yaml).
TEST_F(TargetFileTest, StringsThatStartWithABracketSaveAndLoadBack) {
  for (const std::string& s : {std::string("]x"), std::string("[x"), std::string("}x"),
                               std::string("{x"), std::string("]aper\x83")}) {
    Target t = load_target(write(kTarget));
    t.id = s;
    t.planes[0].name = s;
    const std::string path = file("saved.yaml");
    save_target(path, t);
    const Target back = load_target(path);
    EXPECT_EQ(back.id, s);
    EXPECT_EQ(back.planes[0].name, s);
    EXPECT_EQ(back.point_count(), t.point_count());
  }
}

TEST_F(TargetFileTest, GridSidesAreLimited) {
  const std::string m =
      error_for(replaced(kTarget, "rows: 6, columns: 10", "rows: 100000, columns: 100000"));
  EXPECT_THAT(m, HasSubstr("planes[0].rows: must be at least 1 and at most 1000 (grid points "
                           "along one side), got 100000"));
  EXPECT_THAT(error_for(replaced(kTarget, "columns: 10", "columns: 1001")),
              HasSubstr("planes[0].columns: must be at least 1 and at most 1000"));
  EXPECT_EQ(load_target(write(replaced(kTarget, "columns: 10", "columns: 1000"))).point_count(),
            6 * 1000 + 60);
}

TEST_F(TargetFileTest, TotalPointCountIsLimitedAndComputedWithoutOverflow) {
  const std::string text =
      replaced(replaced(kTarget, "rows: 6, columns: 10", "rows: 1000, columns: 1000"),
               "dot_diameter_mm: 8", "dot_diameter_mm: 0.5");
  EXPECT_THAT(error_for(text), HasSubstr("planes: 1000060 grid points in all, more than the limit "
                                         "of 100000"));
  // A target built in code is counted in 64 bits: 10^10 points saturate instead of wrapping.
  Target t = paper_target();
  t.planes[0].rows = 100000;
  t.planes[0].columns = 100000;
  EXPECT_EQ(t.point_count(), std::numeric_limits<int>::max());
  try {
    validate_target(t, "target");
    ADD_FAILURE() << "validated";
  } catch (const CalibError& e) {
    EXPECT_THAT(e.what(), HasSubstr("got 100000"));
    EXPECT_THAT(e.what(), ::testing::Not(HasSubstr("705032704")));
  }
}

TEST_F(TargetFileTest, AbsurdPitchIsRefusedWithTheNumber) {
  EXPECT_THAT(error_for(replaced(kTarget, "pitch_mm: 20", "pitch_mm: 1e9")),
              HasSubstr("planes[0].pitch_mm: must be positive and at most 1000 mm, got 1e+09 mm"));
  EXPECT_THAT(error_for(replaced(kTarget, "pitch_mm: 20", "pitch_mm: -0.5")),
              HasSubstr("got -0.5 mm"));
  EXPECT_THAT(error_for(replaced(kTarget, "pitch_mm: 20", "pitch_mm: .nan")),
              HasSubstr("planes[0].pitch_mm: not a finite number"));
  Target t = paper_target();
  t.planes[1].pitch_mm = std::numeric_limits<double>::infinity();
  EXPECT_THROW(validate_target(t, "target"), CalibError);
}

TEST_F(TargetFileTest, CoordinatesAreLimited) {
  EXPECT_THAT(
      error_for(replaced(kTarget, "origin: [0, 0, 0]", "origin: [0, 1e300, 0]")),
      HasSubstr("planes[0].origin: entry 1 is 1e+300 mm, beyond the limit of +-1000000 mm"));
  EXPECT_THAT(error_for(replaced(kTarget, "[30, 30]", "[30, -2e6]")),
              HasSubstr("planes[1].first_offset_mm: entry 1 is -2000000 mm"));
}

TEST_F(TargetFileTest, DuplicatedPlaneIsRefusedWithTheNumbers) {
  // The floor again under another name.
  const std::string text =
      std::string(kTarget) +
      "  - { name: floor2, origin: [0, 0, 0], axis_u: [0, 1, 0], axis_v: [1, 0, 0],\n"
      "      rows: 6, columns: 10, pitch_mm: 20, first_offset_mm: [30, 20] }\n";
  EXPECT_THAT(error_for(text),
              HasSubstr("planes[2]: planes[2] (floor2) point (row 0, column 0) at [20, 30, 0] mm "
                        "coincides with planes[0] (floor) point (row 0, column 0); each target "
                        "point may appear once: is a plane given twice?"));
  // Overlapping grids on one plane, shifted by one pitch: the shared points are found too.
  const std::string shifted = replaced(kTarget, "first_offset_mm: [30, 30]",
                                       "first_offset_mm: [30, 30] }\n  - { name: wall2, origin: "
                                       "[0, 0, 0], axis_u: [0, 1, 0], axis_v: [0, 0, 1], rows: 2, "
                                       "columns: 2, pitch_mm: 20, first_offset_mm: [50, 50]");
  EXPECT_THAT(error_for(shifted), HasSubstr("planes[2] (wall2) point (row 0, column 0) at [0, 50, "
                                            "50] mm coincides with planes[1] (wall) point (row 1, "
                                            "column 1)"));
}

TEST_F(TargetFileTest, DuplicatedKeysAreRefused) {
  EXPECT_THAT(error_for(replaced(kTarget, "feature: dots\n", "feature: dots\nid: other\n")),
              HasSubstr("id: the key is given twice"));
  EXPECT_THAT(error_for(replaced(kTarget, "rows: 6, columns: 10", "rows: 6, rows: 7, columns: 10")),
              HasSubstr("planes[0].rows: the key is given twice"));
}

TEST_F(TargetFileTest, IntegersOutOfRangeAreRefusedNotWrapped) {
  // cv::FileStorage alone would read 4294967302 as 6 and accept the file.
  EXPECT_THAT(error_for(replaced(kTarget, "rows: 6", "rows: 4294967302")),
              HasSubstr("planes.rows: line 8: the integer 4294967302 is out of range"));
}

TEST_F(TargetFileTest, EmptyAndNonYamlFilesGetClearMessages) {
  const std::string path = write("");
  EXPECT_EQ(error_loading(path), path + ": the target file is empty; fix the target file");
  EXPECT_THAT(error_for("\n  \n"), HasSubstr("the target file is empty"));
  EXPECT_THAT(error_for("id: x\n"), HasSubstr("not a YAML target file (it does not start with "
                                              "%YAML:1.0)"));
  EXPECT_THAT(error_for("%YAML:1.0\n---\n"), HasSubstr("the target file has no fields"));
  EXPECT_THAT(error_for("%YAML:1.0\n---\n- 1\n"), HasSubstr("expected a map of fields"));
  EXPECT_THAT(error_for(std::string("\x89PNG\r\n\x1a\n\0\0", 10)),
              HasSubstr("is not a target file (it looks like a PNG image)"));
  EXPECT_THAT(error_for("%YAML:1.0\n---\nid: [unclosed\n"), HasSubstr("not valid YAML: line"));
  // Found by fuzz/fuzz_target_file: OpenCV's parser throws std::length_error on a key without
  // a name; it must come back as the file's error.
  EXPECT_THAT(error_for("%YAML:1.0\nplane:\n   origin: [ 0., 0., 0. ]\n   : [ 0., 1., 0. ]\n"),
              HasSubstr("not valid YAML: cannot be parsed"));
  // Found by fuzz/fuzz_rig_file: OpenCV's parser loops forever on text after a document.
  EXPECT_THAT(error_for("%YAML:1.0\n--- a: 1\n--\n-\n"),
              HasSubstr("line 2: text after the document marker '---'"));
  EXPECT_THAT(error_for("%YAML:1.0\n---\nid: x\n...\n--\n-\n"),
              HasSubstr("line 4: a second YAML document or a document end ('...')"));
  // Found by fuzz/fuzz_rig_file and fuzz_target_file (stop 22): the same loop after an indented
  // first field, then "--" or "-" lines.
  EXPECT_THAT(error_for("%YAML:1.l`:td\n i-,l:r\n--\n-"),
              HasSubstr("line 2: the first field is indented"));
  EXPECT_THAT(error_for("%YAML:1.l`:td-\n i-,l:r\n-                 -\n-"),
              HasSubstr("line 2: the first field is indented"));
  EXPECT_THAT(error_for("%YAML:1.0\n---\n# a comment\n\n   origin: [ 0., 0., 0. ]\n"),
              HasSubstr("line 5: the first field is indented"));
  EXPECT_THAT(error_for("%YAML:1.0\n---\nid: x\n-- \n-\n"),
              HasSubstr("line 4: a line that starts with '--'"));
}

TEST_F(TargetFileTest, OnlyRegularFilesWithinTheSizeLimitAreRead) {
  const std::string missing = file("absent.yaml");
  EXPECT_EQ(error_loading(missing), "target file '" + missing + "' does not exist; check the path");
  EXPECT_THAT(error_loading(dir_.path().string()), HasSubstr("is a directory, not a file"));
  const std::string pipe = file("pipe.yaml");
  ASSERT_EQ(::mkfifo(pipe.c_str(), 0600), 0);
  EXPECT_EQ(error_loading(pipe),
            "target file '" + pipe + "' is a FIFO, not a regular file; give a regular file");
  const std::string big = write(kTarget);
  fs::resize_file(big, kMaxTargetFileBytes + 1);
  EXPECT_THAT(error_loading(big), HasSubstr("is 1048577 bytes, more than the limit of 1048576"));
}

}  // namespace
}  // namespace station::calib
