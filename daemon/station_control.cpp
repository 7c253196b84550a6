// The station's control requests: checked, logged with who asked, and queued for the loop.
#include <charconv>
#include <chrono>
#include <string>
#include <utility>

#include "daemon/log.h"
#include "daemon/station.h"
#include "daemon/station_util.h"

namespace station::daemon {

namespace {

using Clock = std::chrono::steady_clock;
using detail::error_reply;
using detail::ok_reply;
using nlohmann::json;

// The part id a PLC register can echo: a decimal uint32, else 0.
std::uint32_t part_number(const std::string& part_id) {
  std::uint32_t n = 0;
  const auto* end = part_id.data() + part_id.size();
  const auto r = std::from_chars(part_id.data(), end, n);
  return (r.ec == std::errc() && r.ptr == end) ? n : 0;
}

}  // namespace

json Station::submit(Job job, std::chrono::seconds timeout) {
  auto reply = std::make_shared<std::promise<json>>();
  auto future = reply->get_future();
  job.reply = reply;
  {
    std::lock_guard lock(mutex_);
    if (stop_) return error_reply("stationd is stopping");
    const bool measuring = job.kind == JobKind::kMeasure;
    if (job_ || (job_running_ && state_ == StationState::kBusy)) {
      ++refused_requests_;
      return error_reply("the station is busy with another measurement or command; try again");
    }
    if (measuring && state_ != StationState::kReady) {
      ++refused_requests_;
      std::string why = std::string("the station is ") + std::string(to_string(state_));
      if (state_ == StationState::kFault) {
        // "in fault 2 (camera-timeout): ...", and what ends it (docs/register-map.md).
        why = "the station is in fault " + std::to_string(static_cast<int>(fault_)) + " (" +
              std::string(to_string(fault_)) + "): " + fault_message_ +
              (fault_ == FaultCode::kCameraDisconnected
                   ? "; it clears by itself when the camera is back"
                   : "; fix the cause, then clear the fault (the PLC's clear fault bit, control "
                     "word 0x0008)");
      }
      if (state_ == StationState::kNotCalibrated) why += " (" + calibration_problem_ + ")";
      return error_reply(why);
    }
    // A calibration, and a snapshot (commissioning looks at the cameras first), need working
    // cameras but no calibration.
    if ((job.kind == JobKind::kCalibrate || job.kind == JobKind::kSnapshot) &&
        state_ != StationState::kReady && state_ != StationState::kNotCalibrated) {
      ++refused_requests_;
      return error_reply(std::string(job.kind == JobKind::kCalibrate ? "cannot calibrate"
                                                                     : "cannot take a snapshot") +
                         " while the station is " + std::string(to_string(state_)) +
                         (fault_message_.empty() ? "" : " (" + fault_message_ + ")"));
    }
    job_ = std::move(job);
    cv_.notify_all();
  }
  // In steps, so that a request queued while stationd stops is answered at once.
  const auto deadline = Clock::now() + timeout;
  while (future.wait_for(std::chrono::milliseconds(100)) != std::future_status::ready) {
    std::lock_guard lock(mutex_);
    if (stop_ && !job_running_) return error_reply("stationd is stopping");
    if (Clock::now() > deadline) {
      return error_reply("no answer from the station loop within " +
                         std::to_string(timeout.count()) + " s");
    }
  }
  return future.get();
}

json Station::handle_control(const json& request, const PeerCredentials& peer) {
  if (!request.is_object() || !request.contains("command") || !request["command"].is_string()) {
    return error_reply(
        "a request is a JSON object with a \"command\" string: status, measure, calibrate, "
        "snapshot or reload");
  }
  const std::string command = request["command"].get<std::string>();
  if (command == "status") return ok_reply(status_json());
  const std::string who = "uid " + std::to_string(peer.uid) + " pid " + std::to_string(peer.pid);
  if (command == "measure") {
    Job job;
    job.kind = JobKind::kMeasure;
    job.source = "stationctl";
    if (request.contains("part_id")) {
      if (!request["part_id"].is_string() || request["part_id"].get<std::string>().size() > 64) {
        return error_reply("part_id must be a string of at most 64 characters");
      }
      job.part_id = request["part_id"].get<std::string>();
      job.part_number = part_number(job.part_id);
    }
    log(Priority::kNotice, "control: measure (part '" + job.part_id + "') from " + who);
    return submit(std::move(job), std::chrono::seconds(120));
  }
  // The other commands change something: each is logged with who asked, then queued.
  const auto queue = [&](JobKind kind, std::string what, std::chrono::seconds timeout) {
    Job job;
    job.kind = kind;
    job.source = "stationctl";
    job.args = request;
    log(Priority::kNotice, "control: " + what + " from " + who);
    return submit(std::move(job), timeout);
  };
  for (const char* key : {"dry_run", "force"}) {
    if (request.contains(key) && !request[key].is_boolean()) {
      return error_reply(std::string(key) + " must be true or false");
    }
  }
  if (request.contains("dir") && !request["dir"].is_string()) {
    return error_reply("dir must be a string: the directory stationd writes the frames into");
  }
  if (command == "calibrate") {
    return queue(JobKind::kCalibrate,
                 std::string("calibrate") + (request.value("dry_run", false) ? " --dry-run" : "") +
                     (request.value("force", false) ? " --force" : ""),
                 std::chrono::seconds(600));
  }
  if (command == "snapshot")
    return queue(JobKind::kSnapshot, "snapshot", std::chrono::seconds(120));
  if (command == "reload") return queue(JobKind::kReload, "reload", std::chrono::seconds(120));
  return error_reply("unknown command '" + command +
                     "'; known: status, measure, calibrate, snapshot, reload");
}

}  // namespace station::daemon
