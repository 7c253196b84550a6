// station-capture: measurement cycles on a stereo rig (real or simulated), with per-camera
// transport figures.
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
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
#include "drivers/capture_cycle.h"
#include "drivers/error.h"
#include "drivers/laser.h"
#include "drivers/registry.h"
#include "drivers/station_devices.h"
#include "drivers/stereo_capture.h"

namespace {

using station::drivers::Camera;
using station::drivers::DeviceError;
using station::drivers::ErrorKind;
using station::drivers::StationDevice;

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
  std::vector<std::string> left_options;
  std::vector<std::string> right_options;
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

// The camera's figures over the measured cycles: `since` is its statistics after the warm-up.
nlohmann::json camera_report(const Camera& camera,
                             const station::drivers::CameraStatistics& since) {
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
          {"frames_completed", stats.completed - since.completed},
          {"frames_failed", stats.failed - since.failed},
          {"timeouts", stats.timeouts - since.timeouts},
          {"missing_packets", stats.missing_packets - since.missing_packets},
          {"resent_packets", stats.resent_packets - since.resent_packets},
          {"resend_requests", stats.resend_requests - since.resend_requests},
          {"underruns", stats.underruns - since.underruns},
          {"reconnects", stats.reconnects - since.reconnects}};
}

// "key=value[,key=value]" items of one option, later keys overriding earlier ones.
void add_backend_options(const char* option, const std::vector<std::string>& items,
                         station::drivers::BackendOptions& into) {
  for (const auto& item : items) {
    try {
      for (const auto& [k, v] : station::drivers::parse_backend_options(item)) into[k] = v;
    } catch (const DeviceError& e) {
      throw DeviceError(ErrorKind::kConfig, "",
                        std::string(option) + " " + item + ": " + e.what() +
                            " (give key=value, e.g. packet_size=1400)");
    }
  }
}

// Names the command-line option of a backend the registry does not know.
void blame_option(const char* option, const std::string& value, const DeviceError& e) {
  if (e.kind() != ErrorKind::kNotFound || !e.device().empty()) return;
  throw DeviceError(e.kind(), "", std::string(option) + " " + value + ": " + e.what());
}

std::string join(const std::vector<std::string>& items) {
  std::string text;
  for (const auto& item : items) text += (text.empty() ? "" : ", ") + item;
  return text.empty() ? "none" : text;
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
      "cycles %d of %d good, %llu desyncs, %llu stale frames discarded, worst left-right skew "
      "%.3f ms, %.2f cycles/s, laser %s\n",
      report["cycles_good"].get<int>(), report["cycles"].get<int>(),
      report["desyncs"].get<unsigned long long>(), report["stale_frames"].get<unsigned long long>(),
      report["worst_skew_ms"].get<double>(), report["cycles_per_second"].get<double>(),
      report["laser"].get<std::string>().c_str());
  for (const auto& problem : report["problems"])
    std::printf("problem: %s\n", problem.get<std::string>().c_str());
  if (report.contains("images")) {
    for (const auto& path : report["images"])
      std::printf("wrote %s\n", path.get<std::string>().c_str());
  }
}

int run(const Options& o) {
  station::drivers::BackendOptions left_options;
  add_backend_options("--option", o.backend_options, left_options);
  station::drivers::BackendOptions right_options = left_options;
  add_backend_options("--left-option", o.left_options, left_options);
  add_backend_options("--right-option", o.right_options, right_options);
  station::drivers::StationDeviceSpecs specs;
  specs.camera_backend = o.backend;
  specs.left = o.left;
  specs.right = o.right;
  specs.left_options = std::move(left_options);
  specs.right_options = std::move(right_options);
  specs.laser = o.laser;
  specs.camera.pixel_format = station::drivers::parse_pixel_format(o.pixel_format);
  specs.camera.exposure_us = o.exposure_us;
  specs.camera.gain_db = o.gain;
  specs.camera.roi = parse_roi(o.roi);
  specs.stereo.grab_timeout = std::chrono::milliseconds(o.timeout_ms);
  specs.stereo.max_skew = std::chrono::microseconds(o.max_skew_us);
  specs.warmup_pairs = o.warmup;
  if (o.trigger == "hardware") {
    if (o.trigger_output.empty()) {
      throw DeviceError(ErrorKind::kConfig, "",
                        "--trigger hardware needs --trigger-output: the line wired to both "
                        "cameras' trigger inputs (gpiod:CHIP:LINE, or sim with --backend sim)");
    }
    specs.trigger_output = o.trigger_output;
  }
  specs.on_open_error = [&o](StationDevice which, const DeviceError& e) {
    if (which == StationDevice::kTriggerOutput)
      blame_option("--trigger-output", o.trigger_output, e);
    if (which == StationDevice::kLaser) blame_option("--laser", o.laser, e);
    if (which == StationDevice::kLeftCamera) blame_option("--backend", o.backend, e);
  };

  // Before any device: a typo in --out should not cost a run of cycles.
  if (!o.out_dir.empty()) {
    std::error_code ec;
    std::filesystem::create_directories(o.out_dir, ec);
    if (ec || !std::filesystem::is_directory(o.out_dir)) {
      throw DeviceError(ErrorKind::kIo, "",
                        "--out " + o.out_dir + ": cannot create the directory (" +
                            (ec ? ec.message() : std::string("a file of that name exists")) +
                            "); give a writable directory");
    }
  }

  // The trigger output, the laser, then the cameras, warmed up (drivers/station_devices.h).
  station::drivers::StationDevices devices = station::drivers::open_station_devices(specs);
  Camera* const left = devices.left.get();
  Camera* const right = devices.right.get();
  station::drivers::Laser* const laser = devices.laser.get();
  station::drivers::StereoCapture& stereo = *devices.stereo;
  // The report covers the measured cycles only.
  const station::drivers::StereoStatistics after_warmup = stereo.statistics();
  const station::drivers::CameraStatistics left_after_warmup = left->statistics();
  const station::drivers::CameraStatistics right_after_warmup = right->statistics();

  int good = 0;
  std::int64_t worst_skew_ns = 0;                           // Of the pairs of the measured cycles.
  std::optional<station::drivers::MeasurementFrames> last;  // Of the last good cycle.
  int last_cycle = -1;
  std::vector<std::string> problems;
  const auto t0 = std::chrono::steady_clock::now();
  for (int cycle = 0; cycle < o.cycles; ++cycle) {
    station::drivers::CycleResult r = station::drivers::run_capture_cycle(stereo, laser);
    if (r.ok()) {
      ++good;
      worst_skew_ns = std::max(
          {worst_skew_ns, std::abs(r.frames->lit.skew_ns), std::abs(r.frames->dark.skew_ns)});
      last = std::move(r.frames);
      last_cycle = cycle;
      continue;
    }
    const bool disconnected = r.error_kind == ErrorKind::kDisconnected;
    std::fprintf(stderr, "<4>cycle %d: %s%s\n", cycle, r.error.c_str(),
                 disconnected ? "; reconnecting" : "");
    problems.push_back("cycle " + std::to_string(cycle) + ": " + r.error);
    if (r.still_disconnected) throw DeviceError(ErrorKind::kDisconnected, "", r.error);
  }
  const double seconds =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  for (Camera* camera : {left, right}) camera->stop();

  nlohmann::json report;
  report["backend"] = o.backend;
  report["left"] = camera_report(*left, left_after_warmup);
  report["right"] = camera_report(*right, right_after_warmup);
  report["cycles"] = o.cycles;
  report["cycles_good"] = good;
  report["desyncs"] = stereo.statistics().desyncs - after_warmup.desyncs;
  report["stale_frames"] = stereo.statistics().stale_frames - after_warmup.stale_frames;
  report["pairs"] = stereo.statistics().pairs - after_warmup.pairs;
  report["warmup_pairs"] = o.warmup;
  report["worst_skew_ms"] = static_cast<double>(worst_skew_ns) / 1e6;
  report["seconds"] = seconds;
  report["cycles_per_second"] = seconds > 0 ? o.cycles / seconds : 0.0;
  report["laser"] = laser ? laser->description() : std::string("none");
  report["problems"] = problems;

  if (!o.out_dir.empty() && !last) {
    std::fprintf(stderr, "<4>station-capture: no cycle was good, nothing written to %s\n",
                 o.out_dir.c_str());
  }
  if (!o.out_dir.empty() && last) {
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
    report["images_cycle"] = last_cycle;  // From 0; the last cycle unless that one failed.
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
  // The help text lists the backends this build has, sim included (registered at start-up).
  const std::string cameras = join(station::drivers::camera_backends());
  const std::string lasers = join(station::drivers::laser_backends());
  const std::string outputs = join(station::drivers::trigger_output_backends());

  CLI::App app{
      "Runs measurement cycles (laser on pair, laser off pair) on a stereo rig and "
      "reports the cameras' transport figures."};
  Options o;
  // Checked by the registry, whose error names the backends this build has and the CMake
  // option that brings back one left out.
  app.add_option("--backend", o.backend, "Camera backend; this build has: " + cameras)->required();
  app.add_option("--left", o.left,
                 "Left camera: IP address, serial or id (aravis), device path (v4l2), "
                 "left or right (sim: the rig's camera)")
      ->required();
  app.add_option("--right", o.right, "Right camera, as --left")->required();
  app.add_option("--laser", o.laser,
                 "Laser: gpiod:CHIP:LINE[:active-low], recording (switches nothing), sim (the "
                 "light the sim cameras see; sim:state_file=PATH for station-fake-camera); "
                 "this build has: " +
                     lasers);
  app.add_option("--cycles", o.cycles, "Measurement cycles to run")->check(CLI::Range(1, 1000000));
  app.add_option("--warmup", o.warmup, "Pairs taken and discarded before the cycles")
      ->check(CLI::Range(0, 1000));
  app.add_option("--exposure-us", o.exposure_us, "Exposure time, us")->check(CLI::Range(1.0, 1e7));
  app.add_option("--gain", o.gain, "Gain (dB where the camera offers SFNC Gain)");
  app.add_option("--pixel-format", o.pixel_format, "Mono8, Mono12 or Mono16");
  app.add_option("--roi", o.roi, "Region of interest WxH[+X+Y] (default: whole sensor)");
  app.add_option("--trigger", o.trigger, "software, or hardware through --trigger-output")
      ->check(CLI::IsMember({"software", "hardware"}));
  app.add_option("--trigger-output", o.trigger_output,
                 "Trigger output: gpiod:CHIP:LINE, or sim; this build has: " + outputs);
  app.add_option("--option", o.backend_options,
                 "Camera backend option key=value for both cameras (repeatable), e.g. "
                 "packet_size=1400 (aravis), scene=cylinder or faults=drop@5 (sim)");
  app.add_option("--left-option", o.left_options,
                 "Backend option for the left camera only (repeatable, overrides --option)");
  app.add_option("--right-option", o.right_options,
                 "Backend option for the right camera only (repeatable, overrides --option)");
  app.add_option("--timeout-ms", o.timeout_ms, "Frame timeout, ms")->check(CLI::Range(1, 600000));
  app.add_option("--max-skew-us", o.max_skew_us, "Largest left-right timestamp difference, us")
      ->check(CLI::Range(1, 10000000));
  app.add_option("--out", o.out_dir, "Write the four frames of the last good cycle as PNG here");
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
