// Correspondence and pixel-pair CSV parsing: layouts, tolerated formatting, every error message.
#include "calib/correspondence_csv.h"

#include <sys/stat.h>
#include <unistd.h>

#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <functional>
#include <sstream>
#include <string>

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include "calib/error.h"
#include "calib/paper_rig.h"
#include "calib/stereo.h"
#include "calib/target.h"
#include "tests/support/files.h"

namespace station::calib {
namespace {

using ::testing::HasSubstr;

Correspondences parse(const std::string& text, const std::string& name = "points.csv") {
  std::istringstream in(text);
  return parse_correspondence_csv(in, name);
}

PixelPairs parse_pairs(const std::string& text, const std::string& name = "pairs.csv") {
  std::istringstream in(text);
  return parse_pixel_pairs_csv(in, name);
}

// The message of the CalibError that `f` throws; a test failure if it throws nothing else.
std::string error_of(const std::function<void()>& f) {
  try {
    f();
  } catch (const CalibError& e) {
    return e.what();
  }
  ADD_FAILURE() << "no CalibError thrown";
  return {};
}

std::string csv_error(const std::string& text) {
  return error_of([&] { parse(text); });
}

class CsvFiles : public ::testing::Test {
 protected:
  std::string write(const std::string& name, const std::string& text) {
    const std::string path = dir_.file(name);
    std::ofstream(path, std::ios::binary) << text;
    return path;
  }
  test_support::TempDir dir_{"csv_test"};
};

TEST(CorrespondenceCsv, MonoWithHeader) {
  const auto c = parse("X,Y,Z,u,v\n1,2,3,4.5,5.5\n10,20,30,40,50\n");
  ASSERT_FALSE(c.stereo());
  ASSERT_EQ(c.camera_names, std::vector<std::string>{"camera"});
  ASSERT_EQ(c.world.size(), 2u);
  ASSERT_EQ(c.image.size(), 1u);
  EXPECT_EQ(c.world[1], Eigen::Vector3d(10, 20, 30));
  EXPECT_EQ(c.image[0][0], Eigen::Vector2d(4.5, 5.5));
  EXPECT_EQ(c.line_numbers, (std::vector<int>{2, 3}));
  EXPECT_EQ(c.source, "points.csv");
}

TEST(CorrespondenceCsv, MonoWithoutHeader) {
  const auto c = parse("1,2,3,4,5\n-1e2,2.5E-3,+3,4,5\n");
  ASSERT_EQ(c.world.size(), 2u);
  EXPECT_EQ(c.world[1], Eigen::Vector3d(-100, 0.0025, 3));
  EXPECT_EQ(c.line_numbers, (std::vector<int>{1, 2}));
}

TEST(CorrespondenceCsv, StereoWithHeaderIsCaseInsensitive) {
  const auto c = parse("x,y,z,UL,vl,uR,VR\n1,2,3,4,5,6,7\n");
  ASSERT_TRUE(c.stereo());
  EXPECT_EQ(c.camera_names, (std::vector<std::string>{"left", "right"}));
  EXPECT_EQ(c.world[0], Eigen::Vector3d(1, 2, 3));
  EXPECT_EQ(c.image[0][0], Eigen::Vector2d(4, 5));
  EXPECT_EQ(c.image[1][0], Eigen::Vector2d(6, 7));
}

TEST(CorrespondenceCsv, StereoWithoutHeader) {
  const auto c = parse("1,2,3,4,5,6,7\n8,9,10,11,12,13,14\n");
  ASSERT_TRUE(c.stereo());
  EXPECT_EQ(c.image[1][1], Eigen::Vector2d(13, 14));
}

TEST(CorrespondenceCsv, CommentsBlankLinesSpacesCrlfBomAndQuotes) {
  const auto c = parse(
      "\xEF\xBB\xBF# exported from the target detector\r\n"
      "\r\n"
      "  X , Y ,Z,\"u\",v\r\n"
      "   # a comment after spaces\r\n"
      " 1 ,\t2 , 3 , 4 , 5 \r\n"
      "\t\r\n"
      "6,7,8,\"9\",10");  // no newline at the end
  ASSERT_EQ(c.world.size(), 2u);
  EXPECT_EQ(c.world[0], Eigen::Vector3d(1, 2, 3));
  EXPECT_EQ(c.image[0][1], Eigen::Vector2d(9, 10));
  EXPECT_EQ(c.line_numbers, (std::vector<int>{5, 7}));
}

TEST(CorrespondenceCsv, WrongColumnCountOnFirstRow) {
  const std::string e = csv_error("# c\n\n1,2,3,4\n");
  EXPECT_THAT(e,
              HasSubstr("points.csv:3: expected 5 or 7 columns (X,Y,Z,u,v or X,Y,Z,uL,vL,uR,vR), "
                        "got 4"));
  EXPECT_THAT(csv_error("1,2,3,4,5,6\n"), HasSubstr("points.csv:1: expected 5 or 7 columns"));
  EXPECT_THAT(csv_error("1,2,3,4,5,\n"), HasSubstr("got 6"));
}

TEST(CorrespondenceCsv, RowDifferentFromFirstRow) {
  const std::string e = csv_error("1,2,3,4,5\n1,2,3,4,5\n\n1,2,3,4,5,6,7\n");
  EXPECT_THAT(e, HasSubstr("points.csv:4: expected 5 columns (X,Y,Z,u,v)"));
  EXPECT_THAT(e, HasSubstr("first data row on line 1, got 7"));
  const std::string h = csv_error("X,Y,Z,uL,vL,uR,vR\n1,2,3,4,5,6,7\n1,2,3,4\n");
  EXPECT_THAT(h, HasSubstr("points.csv:3: expected 7 columns (X,Y,Z,uL,vL,uR,vR)"));
  EXPECT_THAT(h, HasSubstr("header on line 1, got 4"));
}

TEST(CorrespondenceCsv, BadNumbers) {
  EXPECT_THAT(csv_error("1,2,3,4,5\n1,2,3,4,5\n1,abc,3,4,5\n"),
              HasSubstr("points.csv:3: 'abc' in column 2 is not a number"));
  // Partial parses are errors, not the number they start with.
  EXPECT_THAT(csv_error("1.5x,2,3,4,5\n"),
              HasSubstr("points.csv:1: '1.5x' in column 1 is not a number"));
  EXPECT_THAT(csv_error("1,2,3,4,5 6\n"), HasSubstr("'5 6' in column 5 is not a number"));
  EXPECT_THAT(csv_error("1,2,0x10,4,5\n"), HasSubstr("'0x10' in column 3 is not a number"));
  EXPECT_THAT(csv_error("1,2,+-3,4,5\n"), HasSubstr("'+-3' in column 3 is not a number"));
  EXPECT_THAT(csv_error("1,2,3,,5\n"), HasSubstr("points.csv:1: column 4 is empty"));
}

TEST(CorrespondenceCsv, NonFiniteValues) {
  EXPECT_THAT(csv_error("1,2,3,4,5\nnan,2,3,4,5\n"),
              HasSubstr("points.csv:2: 'nan' in column 1 is not a finite number"));
  EXPECT_THAT(csv_error("1,2,3,4,-inf\n"),
              HasSubstr("points.csv:1: '-inf' in column 5 is not a finite number"));
  EXPECT_THAT(csv_error("1,2,3,4,1e999\n"),
              HasSubstr("points.csv:1: '1e999' in column 5 is out of the range"));
}

TEST(CorrespondenceCsv, BadHeader) {
  const std::string e = csv_error("X,Y,Z,a,b\n1,2,3,4,5\n");
  EXPECT_THAT(e, HasSubstr("points.csv:1: header 'X,Y,Z,a,b' does not match"));
  EXPECT_THAT(e, HasSubstr("X,Y,Z,u,v or X,Y,Z,uL,vL,uR,vR"));
  EXPECT_THAT(csv_error("X,Y,Z\n"), HasSubstr("points.csv:1: header 'X,Y,Z' does not match"));
}

TEST(CorrespondenceCsv, NoDataRows) {
  EXPECT_THAT(csv_error(""), HasSubstr("points.csv: no data rows"));
  EXPECT_THAT(csv_error("# only a comment\n\n"), HasSubstr("points.csv: no data rows"));
  EXPECT_THAT(csv_error("X,Y,Z,u,v\r\n"), HasSubstr("points.csv: no data rows"));
}

TEST(CorrespondenceCsv, BinaryGarbageIsAnErrorNotACrash) {
  std::string junk;
  for (int i = 0; i < 4096; ++i) junk += static_cast<char>((i * 7919) % 256);
  const std::string e = csv_error(junk);
  EXPECT_THAT(e, HasSubstr("points.csv:"));
}

TEST(PixelPairsCsv, WithAndWithoutHeader) {
  const auto p = parse_pairs("uL,vL,uR,vR\n1,2,3,4\n# x\n5,6,7,8\n");
  ASSERT_EQ(p.left.size(), 2u);
  EXPECT_EQ(p.left[1], Eigen::Vector2d(5, 6));
  EXPECT_EQ(p.right[1], Eigen::Vector2d(7, 8));
  EXPECT_EQ(p.line_numbers, (std::vector<int>{2, 4}));
  const auto q = parse_pairs("1,2,3,4\r\n");
  ASSERT_EQ(q.left.size(), 1u);
  EXPECT_EQ(q.right[0], Eigen::Vector2d(3, 4));
}

TEST(PixelPairsCsv, Errors) {
  EXPECT_THAT(error_of([] { parse_pairs("1,2,3,4,5\n"); }),
              HasSubstr("pairs.csv:1: expected 4 columns (uL,vL,uR,vR), got 5"));
  EXPECT_THAT(error_of([] { parse_pairs("1,2,3,4\n1,2,x,4\n"); }),
              HasSubstr("pairs.csv:2: 'x' in column 3 is not a number"));
  EXPECT_THAT(error_of([] { parse_pairs("X,Y,Z,u,v\n"); }),
              HasSubstr("pairs.csv:1: header 'X,Y,Z,u,v' does not match 4 columns (uL,vL,uR,vR)"));
  EXPECT_THAT(error_of([] { parse_pairs(""); }), HasSubstr("pairs.csv: no data rows"));
}

TEST_F(CsvFiles, ReadsFilesWithCrlf) {
  const std::string path = write("points.csv", "X,Y,Z,u,v\r\n1,2,3,4,5\r\n6,7,8,9,10\r\n");
  const auto c = read_correspondence_csv(path);
  EXPECT_EQ(c.source, path);
  ASSERT_EQ(c.world.size(), 2u);
  EXPECT_EQ(c.image[0][1], Eigen::Vector2d(9, 10));
  const auto p = read_pixel_pairs_csv(write("pairs.csv", "1,2,3,4\r\n"));
  EXPECT_EQ(p.left.size(), 1u);
}

TEST_F(CsvFiles, FileErrorsNameTheFile) {
  const std::string missing = dir_.file("missing.csv");
  EXPECT_EQ(error_of([&] { read_correspondence_csv(missing); }),
            "correspondence CSV '" + missing + "' does not exist; check the path");
  EXPECT_THAT(error_of([&] { read_pixel_pairs_csv(missing); }),
              HasSubstr("pixel-pair CSV '" + missing + "' does not exist"));
  EXPECT_THAT(error_of([&] { read_correspondence_csv(dir_.path().string()); }),
              HasSubstr("'" + dir_.path().string() + "' is a directory, not a file"));
  const std::string bad = write("bad.csv", "1,2,3,4,5\n1,2,3,4,5\n1,2,3,4,5\n\n1,2,3,4\n");
  EXPECT_THAT(error_of([&] { read_correspondence_csv(bad); }),
              HasSubstr(bad + ":5: expected 5 columns"));
  const std::string empty = write("empty.csv", "");
  EXPECT_THAT(error_of([&] { read_correspondence_csv(empty); }),
              HasSubstr(empty + ": no data rows"));
}

}  // namespace
}  // namespace station::calib

namespace station::calib {
namespace {

// The limits of a CSV file are stated in the messages.
TEST_F(CsvFiles, NonRegularFilesAreRefusedAtOnce) {
  const std::string pipe = dir_.file("pipe.csv");
  ASSERT_EQ(::mkfifo(pipe.c_str(), 0600), 0);
  ::alarm(60);  // a reader blocked on the FIFO fails the test (SIGALRM) instead of hanging it
  EXPECT_EQ(error_of([&] { read_correspondence_csv(pipe); }),
            "correspondence CSV '" + pipe + "' is a FIFO, not a regular file; give a regular file");
  EXPECT_THAT(error_of([&] { read_pixel_pairs_csv(pipe); }), HasSubstr("is a FIFO"));
  // Today /dev/zero would otherwise grow the line buffer to gigabytes before failing.
  EXPECT_THAT(error_of([&] { read_correspondence_csv("/dev/zero"); }),
              HasSubstr("'/dev/zero' is a character device, not a regular file"));
  ::alarm(0);
}

TEST_F(CsvFiles, FileOverTheSizeLimitIsRefusedBeforeItIsRead) {
  const std::string path = write("huge.csv", "1,2,3,4,5\n");
  std::filesystem::resize_file(path, kMaxCsvFileBytes + 1);  // sparse: nothing is written
  const std::string e = error_of([&] { read_correspondence_csv(path); });
  EXPECT_THAT(e, HasSubstr("is " + std::to_string(kMaxCsvFileBytes + 1) + " bytes"));
  EXPECT_THAT(e, HasSubstr("the limit of 67108864 bytes"));
}

TEST(CorrespondenceCsv, LineOverTheLengthLimitNamesItsLine) {
  const std::string ok_line = "1,2,3,4," + std::string(kMaxCsvLineBytes - 8 - 1, '0') + "5";
  ASSERT_EQ(ok_line.size(), kMaxCsvLineBytes);
  EXPECT_EQ(parse("1,2,3,4,5\n" + ok_line + "\n").image[0][1].y(), 5.0);
  const std::string e = csv_error("1,2,3,4,5\n" + ok_line + "0\n");
  EXPECT_THAT(e, HasSubstr("points.csv:2: the line is longer than 4096 bytes"));
  // A stream without line ends stops at the limit, not at the end of memory.
  std::string endless(1 << 20, '1');
  EXPECT_THAT(csv_error(endless), HasSubstr("points.csv:1: the line is longer than 4096 bytes"));
}

// A wrong but plausible pixel (-5000 px) drags the linear solution until good points fall behind
// the camera; the failure must name the wrong point, whose line the CSV gives, not the first one.
TEST(CorrespondenceCsv, WrongPixelOfAStereoFileIsBlamedOnItsLine) {
  const StereoRig rig = paper_rig();
  const Point3List world = paper_target().points();
  std::string text = "X,Y,Z,uL,vL,uR,vR\n# the paper's rig\n";
  for (size_t i = 0; i < world.size(); ++i) {
    const Eigen::Vector2d l = *rig.left.project(world[i]);
    const Eigen::Vector2d r = *rig.right.project(world[i]);
    std::ostringstream row;
    row.precision(17);
    row << world[i].x() << "," << world[i].y() << "," << world[i].z() << ","
        << (i == 9 ? -5000.0 : l.x()) << "," << l.y() << "," << r.x() << "," << r.y() << "\n";
    text += row.str();
  }
  const Correspondences c = parse(text);
  ASSERT_EQ(c.line_numbers[9], 12);
  const std::string e = error_of([&] {
    calibrate_stereo(c.world, c.image[0], c.image[1], rig.left.image_size, rig.right.image_size,
                     RefineOptions{});
  });
  EXPECT_THAT(e, HasSubstr("left: point 9 does not fit the others: without it the linear "
                           "solution fits them to "));
  EXPECT_THAT(e, HasSubstr("check that point's pixel"));
  EXPECT_THAT(e, ::testing::Not(HasSubstr("point 0")));
  // Consistent points calibrate as before.
  Correspondences good = c;
  good.image[0][9] = *rig.left.project(world[9]);
  EXPECT_NO_THROW(calibrate_stereo(good.world, good.image[0], good.image[1], rig.left.image_size,
                                   rig.right.image_size, RefineOptions{}));
}

// The same for one camera's file (stationctl calibrate --points with u,v columns).
TEST(CorrespondenceCsv, WrongPixelOfAOneCameraFileIsBlamedOnItsPoint) {
  const StereoRig rig = paper_rig();
  const Point3List world = paper_target().points();
  Point2List image;
  for (size_t i = 0; i < world.size(); ++i) image.push_back(*rig.left.project(world[i]));
  image[9].x() = -5000.0;
  const std::string e = error_of(
      [&] { calibrate_camera_blaming(world, image, rig.left.image_size, RefineOptions{}, "left"); });
  EXPECT_THAT(e, HasSubstr("left: point 9 does not fit the others"));
  EXPECT_THAT(e, ::testing::Not(HasSubstr("point 0")));
  image[9] = *rig.left.project(world[9]);
  EXPECT_NO_THROW(calibrate_camera_blaming(world, image, rig.left.image_size, RefineOptions{}));
}

TEST(CorrespondenceCsv, AbsurdValueIsBlamedOnItsOwnLine) {
  std::string text = "X,Y,Z,uL,vL,uR,vR\n";
  for (int i = 0; i < 10; ++i) text += std::to_string(i) + ",0,0,100,200,300,400\n";
  text += "# a comment\n\n10,0,0,100,2e9,300,400\n11,0,0,1,2,3,4\n";
  EXPECT_EQ(csv_error(text),
            "points.csv:14: '2e9' in column 5 (vL) is beyond +-1e6 px; check the value on this "
            "line");
  EXPECT_THAT(csv_error("1e7,0,0,1,2\n"), HasSubstr("points.csv:1: '1e7' in column 1 (X) is "
                                                    "beyond +-1e6 mm"));
  EXPECT_EQ(parse("-1e6,0,0,1e6,2\n").world[0].x(), -1e6);
}

}  // namespace
}  // namespace station::calib
