// Image files: the declared size is checked from the PNG or PNM header before any pixel is decoded.
#include "calib/image_file.h"

#include <sys/stat.h>
#include <unistd.h>

#include <cstdint>
#include <filesystem>
#include <fstream>
#include <string>
#include <vector>

#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "calib/error.h"
#include "tests/support/files.h"

namespace station::calib {
namespace {

namespace fs = std::filesystem;
using ::testing::HasSubstr;

std::uint32_t crc32(const std::string& bytes) {
  std::uint32_t crc = 0xffffffffu;
  for (const char ch : bytes) {
    crc ^= static_cast<unsigned char>(ch);
    for (int k = 0; k < 8; ++k) crc = (crc >> 1) ^ (0xedb88320u & (0u - (crc & 1u)));
  }
  return ~crc;
}

std::string be32(std::uint32_t v) {
  return {static_cast<char>(v >> 24), static_cast<char>(v >> 16), static_cast<char>(v >> 8),
          static_cast<char>(v)};
}

std::string chunk(const std::string& type, const std::string& data) {
  return be32(static_cast<std::uint32_t>(data.size())) + type + data + be32(crc32(type + data));
}

// A PNG of a few dozen bytes whose IHDR declares width x height 8-bit grey pixels, with one tiny
// IDAT: decoding it would allocate width * height bytes before finding the data short.
std::string png_declaring(std::uint32_t width, std::uint32_t height) {
  const std::string signature = "\x89PNG\r\n\x1a\n";
  const std::string ihdr = be32(width) + be32(height) + std::string("\x08\x00\x00\x00\x00", 5);
  // zlib stream of one stored (uncompressed) block holding two zero bytes: a row's filter byte
  // and one pixel.
  const std::string idat("\x78\x01\x01\x02\x00\xfd\xff\x00\x00\x00\x02\x00\x01", 13);
  return signature + chunk("IHDR", ihdr) + chunk("IDAT", idat) + chunk("IEND", "");
}

class ImageFileTest : public ::testing::Test {
 protected:
  std::string file(const std::string& name) const { return dir_.file(name); }
  std::string write(const std::string& name, const std::string& bytes) const {
    std::ofstream(file(name), std::ios::binary) << bytes;
    return file(name);
  }
  std::string save(const std::string& name, const cv::Mat& image) const {
    EXPECT_TRUE(cv::imwrite(file(name), image));
    return file(name);
  }

  template <class F>
  static std::string error_of(F&& f) {
    ::alarm(60);  // a hang on a FIFO fails the test (SIGALRM) instead of blocking it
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

  test_support::TempDir dir_{"image-file"};
};

cv::Mat ramp(cv::Size size, int type, double scale) {
  cv::Mat m(size, type);
  for (int r = 0; r < size.height; ++r) {
    for (int c = 0; c < size.width; ++c) {
      const double v = (r * size.width + c) * scale;
      if (type == CV_8U) m.at<std::uint8_t>(r, c) = cv::saturate_cast<std::uint8_t>(v);
      if (type == CV_16U) m.at<std::uint16_t>(r, c) = cv::saturate_cast<std::uint16_t>(v);
    }
  }
  return m;
}

TEST_F(ImageFileTest, Reads8And16BitGreyPngsAsStored) {
  const cv::Mat g8 = ramp({20, 10}, CV_8U, 1.0);
  const cv::Mat back8 = read_grey_image(save("g8.png", g8), "image");
  ASSERT_EQ(back8.type(), CV_8UC1);
  EXPECT_EQ(cv::norm(back8, g8, cv::NORM_INF), 0.0);

  const cv::Mat g16 = ramp({20, 10}, CV_16U, 300.0);
  const cv::Mat back16 = read_grey_image(save("g16.png", g16), "image", {cv::Size(20, 10)});
  ASSERT_EQ(back16.type(), CV_16UC1);
  EXPECT_EQ(cv::norm(back16, g16, cv::NORM_INF), 0.0);
  EXPECT_EQ(back16.at<std::uint16_t>(9, 19), 199 * 300);
}

TEST_F(ImageFileTest, ColourIsConvertedToGrey) {
  cv::Mat bgr(8, 12, CV_8UC3, cv::Scalar(10, 100, 200));
  const cv::Mat grey = read_grey_image(save("c.png", bgr), "image");
  ASSERT_EQ(grey.type(), CV_8UC1);
  // 0.114 B + 0.587 G + 0.299 R.
  EXPECT_NEAR(grey.at<std::uint8_t>(3, 4), 0.114 * 10 + 0.587 * 100 + 0.299 * 200, 1.0);
  EXPECT_EQ(read_image(file("c.png"), "image").channels(), 3);
}

TEST_F(ImageFileTest, ReadsPgmWithCommentsInItsHeader) {
  std::string pgm = "P5\n# made by hand\n3 2\n# max\n255\n";
  pgm += std::string("\x01\x02\x03\x04\x05\x06", 6);
  const cv::Mat m = read_grey_image(write("a.pgm", pgm), "image", {cv::Size(3, 2)});
  ASSERT_EQ(m.size(), cv::Size(3, 2));
  EXPECT_EQ(m.at<std::uint8_t>(1, 2), 6);
}

TEST_F(ImageFileTest, HugeDeclaredPngIsRefusedBeforeDecoding) {
  const std::string bytes = png_declaring(32768, 32767);
  ASSERT_LT(bytes.size(), 100u);
  const std::string path = write("bomb.png", bytes);
  const std::string message = error_of([&] { read_grey_image(path, "left image"); });
  EXPECT_THAT(message, HasSubstr("left image '" + path +
                                 "' is 32768 x 32767 pixels (from its PNG header), 1073709056 "
                                 "pixels, more than the limit of 67108864"));
  // Against a calibration, the expected size is named instead.
  EXPECT_THAT(error_of([&] { read_grey_image(path, "left image", {cv::Size(1280, 1024)}); }),
              HasSubstr("is 32768 x 32767 pixels (from its PNG header), but the calibration's "
                        "images are 1280 x 1024"));
}

TEST_F(ImageFileTest, TheLimitIsThePixelCount) {
  const std::string path = save("small.png", ramp({20, 10}, CV_8U, 1.0));
  ImageLimits limits;
  limits.max_pixels = 200;
  EXPECT_EQ(read_grey_image(path, "image", limits).total(), 200u);
  limits.max_pixels = 199;
  EXPECT_THAT(error_of([&] { read_grey_image(path, "image", limits); }),
              HasSubstr("200 pixels, more than the limit of 199"));
}

TEST_F(ImageFileTest, WrongSizeForTheCalibrationIsNamed) {
  const std::string path = save("small.png", ramp({20, 10}, CV_8U, 1.0));
  EXPECT_EQ(error_of([&] { read_grey_image(path, "right image", {cv::Size(10, 20)}); }),
            "right image '" + path +
                "' is 20 x 10 pixels (from its PNG header), but the calibration's images are "
                "10 x 20; give an image of the calibrated camera, or recalibrate");
}

TEST_F(ImageFileTest, HugeDeclaredPgmIsRefused) {
  const std::string path = write("bomb.pgm", "P5 100000 100000 255\n\x01");
  EXPECT_THAT(error_of([&] { read_grey_image(path, "image"); }),
              HasSubstr("is 100000 x 100000 pixels (from its PNM header)"));
  EXPECT_THAT(error_of([&] { read_grey_image(write("b.pgm", "P5 99999999999 1 255\n"), "image"); }),
              HasSubstr("damaged PNM file (the width is beyond 2^31 - 1)"));
}

TEST_F(ImageFileTest, OtherFormatsAreRefused) {
  EXPECT_THAT(error_of([&] { read_grey_image(write("a.jpg", "\xff\xd8\xff\xe0 JFIF"), "image"); }),
              HasSubstr("is not a PNG or PNM image (it starts with '?\?\?\?'); give a PNG"));
  EXPECT_THAT(error_of([&] { read_grey_image(write("c.yaml", "%YAML:1.0\n"), "image"); }),
              HasSubstr("(it starts with '%YAM'); give a PNG"));
  EXPECT_THAT(error_of([&] { read_grey_image(write("e.png", ""), "image"); }),
              HasSubstr("is not a PNG or PNM image"));
}

TEST_F(ImageFileTest, DamagedPngsAreNamed) {
  EXPECT_THAT(error_of([&] { read_grey_image(write("h.png", "\x89PNG\r\n\x1a\nxx"), "image"); }),
              HasSubstr("damaged PNG file (no IHDR chunk"));
  EXPECT_THAT(error_of([&] { read_grey_image(write("z.png", png_declaring(0, 5)), "image"); }),
              HasSubstr("its header declares 0 x 5 pixels"));
  // A plausible header with too little data: the decoder gives up, and that is said.
  EXPECT_THAT(error_of([&] { read_grey_image(write("t.png", png_declaring(64, 64)), "image"); }),
              HasSubstr("cannot be decoded"));
}

TEST_F(ImageFileTest, FifoAndDirectoryAreRefused) {
  const std::string pipe = file("pipe.png");
  ASSERT_EQ(::mkfifo(pipe.c_str(), 0600), 0);
  EXPECT_THAT(error_of([&] { read_grey_image(pipe, "image"); }), HasSubstr("is a FIFO"));
  EXPECT_THAT(error_of([&] { read_grey_image(dir_.path().string(), "image"); }),
              HasSubstr("is a directory"));
}

}  // namespace
}  // namespace station::calib
