// station-fake-camera: one GigE Vision camera of the simulated rig on this host, until signalled.
#include <pthread.h>
#include <signal.h>

#include <cstdio>
#include <cstring>
#include <exception>
#include <optional>
#include <string>

#include <CLI/CLI.hpp>

#include "calib/target_file.h"
#include "sim/error.h"
#include "sim/fake_gv_server.h"

int main(int argc, char** argv) {
  // Blocked before any thread starts (OpenCV's, the fake camera's), so that sigwait() below is
  // the only receiver and the camera is closed in order.
  sigset_t stop_signals;
  sigemptyset(&stop_signals);
  for (int s : {SIGINT, SIGTERM, SIGHUP}) sigaddset(&stop_signals, s);
  pthread_sigmask(SIG_BLOCK, &stop_signals, nullptr);

  CLI::App app{
      "station-fake-camera: a GigE Vision camera of the simulated rig (Aravis's fake camera "
      "serving rendered frames), until SIGINT or SIGTERM"};
  app.set_version_flag("--version", STATION_VERSION);
  station::sim::FakeGvServerConfig config;
  std::string scene = "cylinder", variant = "dots";
  std::optional<double> speckle;
  app.add_option("--address", config.address, "IPv4 address of this host to answer on")
      ->capture_default_str();
  app.add_option("--serial", config.serial, "serial number (at most 15 characters)")
      ->capture_default_str();
  app.add_option("--camera", config.camera, "which camera of the rig: left or right")
      ->check(CLI::IsMember({"left", "right"}))
      ->capture_default_str();
  app.add_option("--rig", config.scene.rig_path, "rig file (default: the paper rig)");
  app.add_option("--scene", scene, "cylinder (with the laser) or target")
      ->check(CLI::IsMember({"cylinder", "target"}))
      ->capture_default_str();
  app.add_option("--variant", variant, "target features: dots or corners")
      ->check(CLI::IsMember({"dots", "corners"}))
      ->capture_default_str();
  app.add_option("--diameter", config.scene.diameter_mm, "cylinder diameter, mm")
      ->check(CLI::PositiveNumber)
      ->capture_default_str();
  app.add_option("--laser-tilt-deg", config.scene.laser_tilt_deg, "laser roll about its ray")
      ->capture_default_str();
  app.add_option("--speckle", speckle, "laser speckle contrast in [0, 1] (default: the scene's)")
      ->check(CLI::Range(0.0, 1.0));
  app.add_option("--seed", config.scene.seed, "speckle and noise seed")->capture_default_str();
  app.add_option("--noise-scale", config.noise_scale, "0: noise-free frames")
      ->check(CLI::NonNegativeNumber)
      ->capture_default_str();
  app.add_option("--laser-state-file", config.laser_state_file,
                 "file whose first byte is '1' while the laser is on (a sim laser's state_file); "
                 "default: laser always off");
  app.add_option("--camera-address", config.camera_address,
                 "relay: Aravis's fake camera listens on this other address of the host, and a "
                 "relay on --address answers packet resend requests (default: no relay)");
  app.add_option("--lost-ratio", config.gvsp_lost_ratio,
                 "fraction of GVSP packets lost (with --camera-address: by the relay, and resent "
                 "on request; without: by the fake camera, for good)")
      ->check(CLI::Range(0.0, 1.0))
      ->capture_default_str();
  bool no_resend = false;
  app.add_flag("--no-packet-resend", no_resend,
               "with --camera-address: ignore packet resend requests");
  app.add_option("--tick-hz", config.trigger_tick_hz, "software-trigger polling rate, 1..1000")
      ->check(CLI::Range(1.0, 1000.0))
      ->capture_default_str();
  CLI11_PARSE(app, argc, argv);
  config.packet_resend = !no_resend;

  config.scene.scene =
      scene == "target" ? station::sim::SceneKind::kTarget : station::sim::SceneKind::kCylinder;
  config.scene.target = *station::calib::parse_target_feature(variant);
  config.scene.speckle_contrast = speckle;
  try {
    station::sim::FakeGvServer server(config);
    server.start();
    const cv::Size size = server.sensor_size();
    std::printf("station-fake-camera: ready: %s camera as %s on %s:3956%s%s, %dx%d, laser %s\n",
                config.camera.c_str(), config.serial.c_str(), config.address.c_str(),
                server.relayed() ? " relaying to " : "", config.camera_address.c_str(),
                size.width, size.height,
                config.laser_state_file.empty() ? "off" : config.laser_state_file.c_str());
    std::fflush(stdout);
    int signo = 0;
    sigwait(&stop_signals, &signo);
    std::printf("station-fake-camera: %s: stopping after %llu frames\n", strsignal(signo),
                static_cast<unsigned long long>(server.frames_served()));
    return 0;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "station-fake-camera: %s\n", e.what());
    return 2;
  }
}
