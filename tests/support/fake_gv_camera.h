// FakeGvCamera: Aravis's arv-fake-gv-camera-0.8 as a child process, for tests and benchmarks.
#pragma once

#include <chrono>
#include <memory>
#include <string>

#include "tests/support/child_process.h"

namespace station::test_support {

// The path of arv-fake-gv-camera-0.8 (PATH, then /usr/bin); "" if it is not installed.
std::string fake_gv_camera_program();

class FakeGvCamera {
 public:
  // Starts `arv-fake-gv-camera-0.8 -i ADDRESS -s SERIAL [-r LOST_PER_THOUSAND]` and waits until
  // it answers GVCP (at most `ready_timeout`). Throws std::runtime_error with the reason.
  // A fresh process starts from the fake camera's defaults (512x512 Mono8, free run), so a test
  // that starts its own cameras needs no reset of settings left by another client.
  FakeGvCamera(std::string address, std::string serial, int lost_packets_per_thousand = 0,
               std::chrono::milliseconds ready_timeout = std::chrono::milliseconds(5000));

  const std::string& address() const { return address_; }
  const std::string& serial() const { return serial_; }
  pid_t pid() const { return process_ ? process_->pid() : -1; }
  bool running() const { return process_ && process_->running(); }

  // SIGKILL: the camera vanishes the way a pulled cable looks to the host.
  void kill();
  // Starts it again with the same address and serial.
  void restart(std::chrono::milliseconds ready_timeout = std::chrono::milliseconds(5000));

 private:
  void launch(std::chrono::milliseconds ready_timeout);

  std::string address_;
  std::string serial_;
  int lost_per_thousand_;
  std::unique_ptr<ChildProcess> process_;
};

}  // namespace station::test_support
