// GaussianDerivatives against OpenCV: the six derivative images of the laser-off-subtracted
// frame equal cv::sepFilter2D's (BORDER_REPLICATE) to float rounding, for every pixel type, with
// and without the laser-off frame, for rectangles at the frame's borders and of every width
// modulo the register length.
#include <gtest/gtest.h>

#include <array>
#include <cmath>

#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>

#include "measure/stripe_derivatives.h"

namespace station::measure {
namespace {

// Integrated-Gaussian-like kernels of radius 6: any symmetric order 0 and 2 and antisymmetric
// order 1 kernels do (the filter relies on that symmetry, as Steger's kernels have it).
void test_kernels(int radius, cv::Mat kernels[3]) {
  const double sigma = radius / 3.5;
  for (int o = 0; o < 3; ++o) kernels[o].create(2 * radius + 1, 1, CV_32F);
  double sum = 0.0;
  for (int m = -radius; m <= radius; ++m) {
    const double g = std::exp(-0.5 * m * m / (sigma * sigma));
    kernels[0].at<float>(m + radius) = static_cast<float>(g);
    kernels[1].at<float>(m + radius) = static_cast<float>(m / (sigma * sigma) * g);
    kernels[2].at<float>(m + radius) = static_cast<float>((m * m / (sigma * sigma) - 1.0) * g);
    sum += g;
  }
  kernels[0] /= sum;
}

// Expected: cv::sepFilter2D of max(on - off, 0) (as float) with x kernel kx, y kernel ky.
cv::Mat reference(const cv::Mat& on, const cv::Mat& off, const cv::Mat& kx, const cv::Mat& ky) {
  cv::Mat a, b, diff;
  on.convertTo(a, CV_32F);
  if (off.empty()) {
    diff = a;
  } else {
    off.convertTo(b, CV_32F);
    diff = cv::max(a - b, 0.0);
  }
  cv::Mat out;
  cv::sepFilter2D(diff, out, CV_32F, kx, ky, cv::Point(-1, -1), 0.0, cv::BORDER_REPLICATE);
  return out;
}

cv::Mat random_frame(cv::Size size, int type) {
  cv::Mat m(size, type);
  const double top = type == CV_8U ? 255.0 : type == CV_16U ? 4095.0 : 1000.0;
  cv::randu(m, 0.0, top);
  return m;
}

struct Case {
  int type;
  bool with_off;
};

class DerivativesMatchOpenCv : public ::testing::TestWithParam<Case> {};

TEST_P(DerivativesMatchOpenCv, OnRectanglesOfEveryWidthAndAtTheBorders) {
  const Case param = GetParam();
  cv::theRNG().state = 12345;
  const cv::Size size(101, 77);
  const cv::Mat on = random_frame(size, param.type);
  const cv::Mat off = param.with_off ? random_frame(size, param.type) : cv::Mat();
  const int radius = 6;
  cv::Mat kernels[3];
  test_kernels(radius, kernels);
  GaussianDerivatives filter;
  filter.set_kernels(kernels);
  // out[k] = (x order, y order): r (0,0), rx (1,0), ry (0,1), rxx (2,0), rxy (1,1), ryy (0,2).
  const int orders[6][2] = {{0, 0}, {1, 0}, {0, 1}, {2, 0}, {1, 1}, {0, 2}};
  std::array<cv::Mat, 6> expected;
  for (int k = 0; k < 6; ++k) {
    expected[k] = reference(on, off, kernels[orders[k][0]], kernels[orders[k][1]]);
  }
  const double top = param.type == CV_8U ? 255.0 : param.type == CV_16U ? 4095.0 : 1000.0;
  // Float sums of 13 x 13 terms of up to `top`: the rounding is a few 1e-7 of the sum of |terms|.
  const double tolerance = 2e-5 * top;
  std::vector<cv::Rect> rects = {cv::Rect(0, 0, size.width, size.height), cv::Rect(0, 0, 5, 9),
                                 cv::Rect(size.width - 3, size.height - 4, 3, 4),
                                 cv::Rect(2, size.height - 1, 40, 1)};
  for (int w = 1; w <= 33; ++w) rects.emplace_back(30, 20 + w % 7, w, 11);
  for (const cv::Rect& rect : rects) {
    std::array<cv::Mat, 6> out;
    for (auto& o : out) o = cv::Mat(size, CV_32F, cv::Scalar(-12345.0f));
    filter.compute(on, off, rect, out);
    for (int k = 0; k < 6; ++k) {
      cv::Mat inside = cv::Mat::zeros(size, CV_8U);
      inside(rect).setTo(1);
      double worst = 0.0;
      int untouched_changed = 0;
      for (int y = 0; y < size.height; ++y) {
        for (int x = 0; x < size.width; ++x) {
          const float got = out[k].at<float>(y, x);
          if (inside.at<unsigned char>(y, x)) {
            worst =
                std::max(worst, std::abs(static_cast<double>(got) - expected[k].at<float>(y, x)));
          } else if (got != -12345.0f) {
            ++untouched_changed;
          }
        }
      }
      EXPECT_LE(worst, tolerance) << "derivative " << k << " in rect " << rect;
      EXPECT_EQ(untouched_changed, 0) << "derivative " << k << " written outside rect " << rect;
    }
  }
}

INSTANTIATE_TEST_SUITE_P(Types, DerivativesMatchOpenCv,
                         ::testing::Values(Case{CV_8U, true}, Case{CV_8U, false},
                                           Case{CV_16U, true}, Case{CV_32F, true},
                                           Case{CV_32F, false}),
                         [](const ::testing::TestParamInfo<Case>& info) {
                           const char* depth = info.param.type == CV_8U    ? "u8"
                                               : info.param.type == CV_16U ? "u16"
                                                                           : "f32";
                           return std::string(depth) + (info.param.with_off ? "WithOff" : "NoOff");
                         });

}  // namespace
}  // namespace station::measure
