// station-capture: measurement cycles on a real stereo rig, with per-camera transport figures.
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <iostream>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include <CLI/CLI.hpp>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>

#include "drivers/camera.h"
#include "drivers/error.h"
#include "drivers/laser.h"
#include "drivers/registry.h"
#include "drivers/stereo_capture.h"

namespace {

using station::drivers::Camera;
using station::drivers::CameraConfig;
using station::drivers::DeviceError;
using station::drivers::ErrorKind;

constexpr int kExitCyclesFailed = 1;
constexpr int kExitBadInput = 2;

struct Options {
  std::string backend;
  std::string left;
  std::string right;
  std::string laser;
  std::string trigger = "software";
  std::string trigger_output;
  int cycles = 10;
  int warmup = 1;
  std::optional<double> exposure_us;
  std::optional<double> gain;
  std::string pixel_format = "Mono8";
  std::string roi;
  std::vector<std::string> backend_options;
  std::string out_dir;
  int timeout_ms = 2000;
  int max_skew_us = 10000;
  bool json = false;
};

station::drivers::Roi parse_roi(const std::string& text) {
  station::drivers::Roi roi;
  if (text.empty()) return roi;
  char sep1 = 0;
  int consumed = 0;
  if (std::sscanf(text.c_str(), "%dx%d%n", &roi.width, &roi.height, &consumed) != 2) {
    throw DeviceError(ErrorKind::kConfig, "", "--roi " + text + ": use WxH or WxH+X+Y");
  }
  if (text.size() > static_cast<size_t>(consumed)) {
    if (std::sscanf(text.c_str() + consumed, "%c%d+%d", &sep1, &roi.x, &roi.y) != 3 ||
        sep1 != '+') {
      throw DeviceError(ErrorKind::kConfig, "", "--roi " + text + ": use WxH or WxH+X+Y");
    }
  }
  return roi;
}

nlohmann::json camera_report(const Camera& camera) {
  const auto info = camera.info();
  const auto stats = camera.statistics();
  const auto size = camera.frame_size();
  return {{"id", info.id},
          {"vendor", info.vendor},
          {"model", info.model},
          {"serial", info.serial},
          {"address", info.address},
          {"pixel_format", std::string(station::drivers::to_string(camera.config().pixel_format))},
          {"width", size.width},
          {"height", size.height},
          {"frames_completed", stats.completed},
          {"frames_failed", stats.failed},
          {"timeouts", stats.timeouts},
          {"missing_packets", stats.missing_packets},
          {"resent_packets", stats.resent_packets},
          {"resend_requests", stats.resend_requests},
          {"underruns", stats.underruns},
          {"reconnects", stats.reconnects}};
}

void print_text(const nlohmann::json& report) {
  for (const char* side : {"left", "right"}) {
    const auto& c = report[side];
    std::printf(
        "%-5s %s %s serial %s (%s): %s %dx%d, frames %llu completed %llu failed, "
        "%llu missing packets, %llu resent\n",
        side, c["vendor"].get<std::string>().c_str(), c["model"].get<std::string>().c_str(),
        c["serial"].get<std::string>().c_str(), c["address"].get<std::string>().c_str(),
        c["pixel_format"].get<std::string>().c_str(), c["width"].get<int>(), c["height"].get<int>(),
        c["frames_completed"].get<unsigned long long>(),
        c["frames_failed"].get<unsigned long long>(),
        c["missing_packets"].get<unsigned long long>(),
        c["resent_packets"].get<unsigned long long>());
  }
  std::printf(
      "cycles %d of %d good, %llu desyncs, worst left-right skew %.3f ms, "
      "%.2f cycles/s, laser %s\n",
      report["cycles_good"].get<int>(), report["cycles"].get<int>(),
      report["desyncs"].get<unsigned long long>(), report["worst_skew_ms"].get<double>(),
      report["cycles_per_second"].get<double>(), report["laser"].get<std::string>().c_str());
  if (report.contains("images")) {
    for (const auto& path : report["images"])
      std::printf("wrote %s\n", path.get<std::string>().c_str());
  }
}

int run(const Options& o) {
  station::drivers::BackendOptions backend_options;
  for (const auto& item : o.backend_options) {
    for (const auto& [k, v] : station::drivers::parse_backend_options(item)) backend_options[k] = v;
  }
  CameraConfig config;
  config.pixel_format = station::drivers::parse_pixel_format(o.pixel_format);
  config.exposure_us = o.exposure_us;
  config.gain_db = o.gain;
  config.roi = parse_roi(o.roi);
  station::drivers::StereoCaptureConfig stereo_config;
  stereo_config.grab_timeout = std::chrono::milliseconds(o.timeout_ms);
  stereo_config.max_skew = std::chrono::microseconds(o.max_skew_us);
  std::unique_ptr<station::drivers::TriggerOutput> trigger_output;
  if (o.trigger == "hardware") {
    if (o.trigger_output.empty()) {
      throw DeviceError(ErrorKind::kConfig, "",
                        "--trigger hardware needs --trigger-output gpiod:CHIP:LINE");
    }
    trigger_output = station::drivers::open_trigger_output(o.trigger_output);
    config.trigger = station::drivers::TriggerMode::kHardware;
    stereo_config.trigger = station::drivers::StereoTrigger::kHardware;
    stereo_config.trigger_output = trigger_output.get();
  } else {
    config.trigger = station::drivers::TriggerMode::kSoftware;
  }

  // The laser first: if it cannot be driven there is no point in opening cameras.
  std::unique_ptr<station::drivers::Laser> laser;
  if (!o.laser.empty()) laser = station::drivers::open_laser(o.laser);

  auto left = station::drivers::open_camera(o.backend, o.left, backend_options);
  auto right = station::drivers::open_camera(o.backend, o.right, backend_options);
  for (Camera* camera : {left.get(), right.get()}) {
    camera->configure(config);
    camera->start();
  }
  station::drivers::StereoCapture stereo(*left, *right, stereo_config);
  // Many cameras deliver their first frame after AcquisitionStart late or with old settings:
  // pairs taken and thrown away before the measured cycles.
  for (int i = 0; i < o.warmup; ++i) {
    try {
      stereo.capture();
    } catch (const DeviceError& e) {
      if (e.kind() != ErrorKind::kDesync && e.kind() != ErrorKind::kDroppedFrame) throw;
    }
  }
  const auto warmup_desyncs = stereo.statistics().desyncs;
  const auto warmup_pairs = stereo.statistics().pairs;

  int good = 0;
  std::optional<station::drivers::MeasurementFrames> last;
  std::vector<std::string> problems;
  const auto t0 = std::chrono::steady_clock::now();
  for (int cycle = 0; cycle < o.cycles; ++cycle) {
    try {
      station::drivers::MeasurementFrames frames;
      if (laser) {
        frames = station::drivers::capture_measurement(stereo, *laser);
      } else {
        frames.lit = stereo.capture();
        frames.dark = stereo.capture();
      }
      ++good;
      if (cycle == o.cycles - 1) last = std::move(frames);
    } catch (const DeviceError& e) {
      if (e.kind() == ErrorKind::kDisconnected) {
        std::fprintf(stderr, "<4>%s; reconnecting\n", e.what());
        stereo.reconnect(std::chrono::seconds(5));
        problems.push_back(e.what());
        continue;
      }
      if (e.kind() != ErrorKind::kDesync && e.kind() != ErrorKind::kDroppedFrame &&
          e.kind() != ErrorKind::kTimeout) {
        throw;
      }
      std::fprintf(stderr, "<4>cycle %d: %s\n", cycle, e.what());
      problems.push_back(e.what());
    }
  }
  const double seconds =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  for (Camera* camera : {left.get(), right.get()}) camera->stop();

  nlohmann::json report;
  report["backend"] = o.backend;
  report["left"] = camera_report(*left);
  report["right"] = camera_report(*right);
  report["cycles"] = o.cycles;
  report["cycles_good"] = good;
  report["desyncs"] = stereo.statistics().desyncs - warmup_desyncs;
  report["pairs"] = stereo.statistics().pairs - warmup_pairs;
  report["warmup_pairs"] = o.warmup;
  report["worst_skew_ms"] = static_cast<double>(stereo.statistics().worst_skew_ns) / 1e6;
  report["seconds"] = seconds;
  report["cycles_per_second"] = seconds > 0 ? o.cycles / seconds : 0.0;
  report["laser"] = laser ? laser->description() : std::string("none");
  report["problems"] = problems;

  if (!o.out_dir.empty() && last) {
    std::filesystem::create_directories(o.out_dir);
    std::vector<std::string> written;
    const std::vector<std::pair<std::string, const cv::Mat*>> images = {
        {"left_lit.png", &last->lit.left.image},
        {"right_lit.png", &last->lit.right.image},
        {"left_dark.png", &last->dark.left.image},
        {"right_dark.png", &last->dark.right.image}};
    for (const auto& [name, image] : images) {
      const std::string path = (std::filesystem::path(o.out_dir) / name).string();
      if (!cv::imwrite(path, *image)) {
        throw DeviceError(ErrorKind::kIo, "",
                          "could not write " + path + ": check that the directory is writable");
      }
      written.push_back(path);
    }
    report["images"] = written;
  }

  if (o.json) {
    std::cout << report.dump(2) << "\n";
  } else {
    print_text(report);
  }
  return good == o.cycles ? 0 : kExitCyclesFailed;
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{
      "Runs measurement cycles (laser on pair, laser off pair) on a stereo rig and "
      "reports the cameras' transport figures."};
  Options o;
  // Checked by the registry, which names the backends this build has.
  app.add_option("--backend", o.backend, "Camera backend: aravis, v4l2")->required();
  app.add_option("--left", o.left, "Left camera: IP address, serial or id (aravis), path (v4l2)")
      ->required();
  app.add_option("--right", o.right, "Right camera")->required();
  app.add_option("--laser", o.laser, "Laser: gpiod:CHIP:LINE[:active-low], recording, sim");
  app.add_option("--cycles", o.cycles, "Measurement cycles to run")->check(CLI::Range(1, 1000000));
  app.add_option("--warmup", o.warmup, "Pairs taken and discarded before the cycles")
      ->check(CLI::Range(0, 1000));
  app.add_option("--exposure-us", o.exposure_us, "Exposure time, us")->check(CLI::Range(1.0, 1e7));
  app.add_option("--gain", o.gain, "Gain (dB where the camera offers SFNC Gain)");
  app.add_option("--pixel-format", o.pixel_format, "Mono8, Mono12 or Mono16");
  app.add_option("--roi", o.roi, "Region of interest WxH[+X+Y] (default: whole sensor)");
  app.add_option("--trigger", o.trigger, "software, or hardware through --trigger-output")
      ->check(CLI::IsMember({"software", "hardware"}));
  app.add_option("--trigger-output", o.trigger_output, "Trigger output: gpiod:CHIP:LINE");
  app.add_option("--option", o.backend_options,
                 "Backend option key=value (repeatable), e.g. packet_size=1400");
  app.add_option("--timeout-ms", o.timeout_ms, "Frame timeout, ms")->check(CLI::Range(1, 600000));
  app.add_option("--max-skew-us", o.max_skew_us, "Largest left-right timestamp difference, us")
      ->check(CLI::Range(1, 10000000));
  app.add_option("--out", o.out_dir, "Write the last cycle's four frames as PNG here");
  app.add_flag("--json", o.json, "Machine-readable report on stdout");
  try {
    app.parse(argc, argv);
  } catch (const CLI::CallForHelp& e) {
    return app.exit(e);
  } catch (const CLI::ParseError& e) {
    app.exit(e);
    return kExitBadInput;
  }
  try {
    return run(o);
  } catch (const DeviceError& e) {
    std::fprintf(stderr, "<3>station-capture: %s\n", e.what());
    if (o.json) {
      std::cout << nlohmann::json{{"error", e.what()},
                                  {"kind", std::string(station::drivers::to_string(e.kind()))}}
                       .dump(2)
                << "\n";
    }
    return kExitBadInput;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "<3>station-capture: %s\n", e.what());
    return kExitBadInput;
  }
}
