// Fuzz target: a frame given to `stationctl measure`, read as its image loader reads it
// (calib::read_grey_image, the size checked from the header against the calibration before any
// pixel is decoded, daemon/cmd_measure.cpp read_frame), then measured by the Pipeline with a fixed
// calibration and a fixed right frame.
//
// Fixed data (fuzz/data/measure/, made with station-sim from a rig of an eighth of the paper
// rig's resolution, docs/fuzzing.md): calib.yaml (160 x 128 cameras) and right.png. Input: the
// left frame, PNG or PNM. A frame that does not fit the calibration is refused with the
// project's error; one that does is measured, 8-bit against the right frame, 16-bit against it
// scaled to 16 bits. A frame of another size is also decoded without the expected size (as for a
// calibration without image sizes) and must give an invalid result, not a crash.
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <string>

#include <opencv2/core.hpp>

#include "calib/calib_file.h"
#include "calib/error.h"
#include "calib/image_file.h"
#include "fuzz/fuzz_support.h"
#include "measure/error.h"
#include "measure/pipeline.h"

#ifndef STATION_FUZZ_DATA_DIR
#error "STATION_FUZZ_DATA_DIR: the directory of the fixed calibration and frame (fuzz/data)"
#endif

namespace {

using station::fuzz::fail;
namespace calib = station::calib;
namespace measure = station::measure;

struct Fixed {
  calib::CalibrationData data;
  const calib::Camera* left = nullptr;
  const calib::Camera* right = nullptr;
  cv::Mat right8, right16;
  measure::Pipeline pipeline;

  static measure::PipelineOptions options() {
    measure::PipelineOptions o;
    o.model = measure::FitModel::kEllipse;  // one pair, no axis needed
    o.stripe_threads = 1;                   // no worker thread: one input, one thread
    return o;
  }

  Fixed() : pipeline(options()) {
    const std::string dir = std::string(STATION_FUZZ_DATA_DIR) + "/measure/";
    try {
      data = calib::load_calibration(dir + "calib.yaml");
      left = &data.find("left")->camera;
      right = &data.find("right")->camera;
      const calib::ImageLimits limits{cv::Size(right->image_size.width, right->image_size.height)};
      right8 = calib::read_grey_image(dir + "right.png", "right image", limits);
    } catch (const std::exception& e) {
      fail(std::string("the fixed data of the measure target: ") + e.what());
    }
    right8.convertTo(right16, CV_16U, 257.0);
  }
};

Fixed& fixed() {
  static Fixed f;
  return f;
}

void check(const measure::Result& r) {
  if (r.valid()) {
    if (!std::isfinite(r.diameter_mm) || r.diameter_mm <= 0.0 || !std::isfinite(r.uncertainty_mm) ||
        r.uncertainty_mm < 0.0 || !r.reason.empty())
      fail("a valid result without a finite positive diameter and uncertainty");
  } else if (r.reason.empty() || !std::isnan(r.diameter_mm)) {
    fail("an invalid result without a reason, or with a diameter");
  }
}

void measure_left(Fixed& f, const cv::Mat& left) {
  const cv::Mat& right = left.depth() == CV_16U ? f.right16 : f.right8;
  try {
    check(f.pipeline.measure_pair(*f.left, *f.right, left, right));
  } catch (const measure::MeasureError&) {
    // The project's error for frames that the pipeline cannot take.
  }
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  Fixed& f = fixed();
  const std::string path = station::fuzz::write_input("left.png", data, size);
  calib::ImageLimits limits;
  limits.expected = cv::Size(f.left->image_size.width, f.left->image_size.height);
  try {
    measure_left(f, calib::read_grey_image(path, "left image", limits));
    return 0;
  } catch (const calib::CalibError&) {
  }
  // Refused for its size or its content: without the expected size, a frame of up to four times
  // the calibration's pixels is decoded and must be refused by the pipeline with a reason.
  calib::ImageLimits loose;
  loose.max_pixels = 4LL * limits.expected.area();
  try {
    const cv::Mat left = calib::read_grey_image(path, "left image", loose);
    if (left.size() == limits.expected) fail("a frame refused with its expected size, not without");
    measure_left(f, left);
  } catch (const calib::CalibError&) {
  }
  return 0;
}
