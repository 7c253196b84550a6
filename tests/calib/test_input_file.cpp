// Input files: regular files only (a FIFO is refused without being opened), sizes bounded.
#include "calib/input_file.h"

#include <sys/stat.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <string>

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include "calib/error.h"
#include "tests/support/files.h"

namespace station::calib {
namespace {

namespace fs = std::filesystem;
using ::testing::HasSubstr;

class InputFileTest : public ::testing::Test {
 protected:
  std::string file(const std::string& name) const { return dir_.file(name); }
  std::string write(const std::string& name, const std::string& text) const {
    std::ofstream(file(name), std::ios::binary) << text;
    return file(name);
  }

  // The message of the CalibError that `f` throws; a hang (a FIFO opened for reading waits for a
  // writer) is ended by SIGALRM, which fails the test instead of blocking it forever.
  template <class F>
  static std::string error_of(F&& f) {
    ::alarm(60);
    std::string message;
    try {
      f();
      ADD_FAILURE() << "no CalibError";
    } catch (const CalibError& e) {
      message = e.what();
    }
    ::alarm(0);
    return message;
  }

  test_support::TempDir dir_{"input-file"};
};

TEST_F(InputFileTest, ReadsARegularFileWhole) {
  const std::string path = write("a.txt", std::string("abc\0def", 7));
  EXPECT_NO_THROW(require_regular_file(path, "test file"));
  EXPECT_EQ(read_file_limited(path, "test file", 7), std::string("abc\0def", 7));
  EXPECT_EQ(read_file_limited(write("empty", ""), "test file", 0), "");
}

TEST_F(InputFileTest, FollowsSymlinks) {
  const std::string target = write("real.yaml", "x: 1\n");
  fs::create_symlink(target, file("link.yaml"));
  EXPECT_EQ(read_file_limited(file("link.yaml"), "test file", 100), "x: 1\n");
  fs::create_symlink(file("nowhere"), file("dangling"));
  EXPECT_THAT(error_of([&] { require_regular_file(file("dangling"), "test file"); }),
              HasSubstr("does not exist; check the path"));
}

TEST_F(InputFileTest, MissingFileIsNamed) {
  const std::string path = file("missing.yaml");
  EXPECT_EQ(error_of([&] { require_regular_file(path, "calibration file"); }),
            "calibration file '" + path + "' does not exist; check the path");
  EXPECT_EQ(error_of([&] { read_file_limited(path, "calibration file", 10); }),
            "calibration file '" + path + "' does not exist; check the path");
  EXPECT_THAT(error_of([&] { require_regular_file(file("missing/below"), "target file"); }),
              HasSubstr("does not exist"));
}

TEST_F(InputFileTest, DirectoryIsCalledADirectory) {
  const std::string path = dir_.path().string();
  EXPECT_EQ(error_of([&] { read_file_limited(path, "target file", 10); }),
            "target file '" + path + "' is a directory, not a file; give the file in it");
}

TEST_F(InputFileTest, FifoIsRefusedWithoutBlocking) {
  const std::string path = file("pipe");
  ASSERT_EQ(::mkfifo(path.c_str(), 0600), 0);
  const std::string expected =
      "rig file '" + path + "' is a FIFO, not a regular file; give a regular file";
  EXPECT_EQ(error_of([&] { require_regular_file(path, "rig file"); }), expected);
  EXPECT_EQ(error_of([&] { read_file_limited(path, "rig file", 100); }), expected);
}

TEST_F(InputFileTest, CharacterDeviceIsRefused) {
  // /dev/zero would grow a reader's buffer without end; /dev/null would read as empty.
  EXPECT_EQ(error_of([&] { read_file_limited("/dev/zero", "CSV file", 100); }),
            "CSV file '/dev/zero' is a character device, not a regular file; give a regular file");
  EXPECT_THAT(error_of([&] { require_regular_file("/dev/null", "CSV file"); }),
              HasSubstr("is a character device"));
}

TEST_F(InputFileTest, FileOverTheLimitIsRefusedWithBothSizes) {
  const std::string path = write("big.csv", std::string(1001, 'x'));
  EXPECT_EQ(read_file_limited(path, "CSV file", 1001).size(), 1001u);
  const std::string message = error_of([&] { read_file_limited(path, "CSV file", 1000); });
  EXPECT_THAT(message, HasSubstr("CSV file '" + path + "' is 1001 bytes"));
  EXPECT_THAT(message, HasSubstr("more than the limit of 1000 bytes"));
}

TEST_F(InputFileTest, EmptyPathIsRefused) {
  EXPECT_THAT(error_of([&] { require_regular_file("", "image"); }), HasSubstr("no path given"));
}

}  // namespace
}  // namespace station::calib
