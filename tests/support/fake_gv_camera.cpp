// FakeGvCamera: spawn, wait for its GVCP port to answer, kill and restart.
#include "tests/support/fake_gv_camera.h"

#include <signal.h>

#include <stdexcept>
#include <thread>
#include <vector>

#include "drivers/aravis/gvcp_probe.h"

namespace station::test_support {

std::string fake_gv_camera_program() { return find_program("arv-fake-gv-camera-0.8"); }

FakeGvCamera::FakeGvCamera(std::string address, std::string serial, int lost_packets_per_thousand,
                           std::chrono::milliseconds ready_timeout)
    : address_(std::move(address)),
      serial_(std::move(serial)),
      lost_per_thousand_(lost_packets_per_thousand) {
  launch(ready_timeout);
}

void FakeGvCamera::launch(std::chrono::milliseconds ready_timeout) {
  const std::string program = fake_gv_camera_program();
  if (program.empty()) {
    throw std::runtime_error(
        "arv-fake-gv-camera-0.8 not found on PATH or in /usr/bin (Debian package "
        "aravis-tools-cli)");
  }
  std::vector<std::string> argv = {program, "-i", address_, "-s", serial_};
  if (lost_per_thousand_ > 0) {
    argv.push_back("-r");
    argv.push_back(std::to_string(lost_per_thousand_));
  }
  process_ = std::make_unique<ChildProcess>(argv);
  drivers::aravis::GvcpProbe probe(address_);
  const auto deadline = std::chrono::steady_clock::now() + ready_timeout;
  while (std::chrono::steady_clock::now() < deadline) {
    if (!process_->running()) {
      throw std::runtime_error("arv-fake-gv-camera-0.8 -i " + address_ +
                               " exited at once (address not on an interface, or port 3956 taken)");
    }
    if (probe.probe(std::chrono::milliseconds(100), 1) == drivers::aravis::ProbeResult::kAlive) return;
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  process_.reset();
  throw std::runtime_error("arv-fake-gv-camera-0.8 on " + address_ +
                           " did not answer GVCP within " + std::to_string(ready_timeout.count()) +
                           " ms");
}

void FakeGvCamera::kill() {
  if (process_) process_->kill(SIGKILL, std::chrono::milliseconds(2000));
}

void FakeGvCamera::restart(std::chrono::milliseconds ready_timeout) {
  process_.reset();
  launch(ready_timeout);
}

}  // namespace station::test_support
