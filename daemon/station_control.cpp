// The station's control requests: checked, logged with who asked, and queued for the loop.
#include <charconv>
#include <chrono>
#include <string>
#include <utility>
#include <variant>

#include "daemon/control_request.h"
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
  const auto checked = check_control_request(request);
  if (const auto* problem = std::get_if<std::string>(&checked)) return error_reply(*problem);
  const ControlRequest& r = std::get<ControlRequest>(checked);
  if (r.command == ControlCommand::kStatus) return ok_reply(status_json());
  const std::string who = "uid " + std::to_string(peer.uid) + " pid " + std::to_string(peer.pid);
  if (r.command == ControlCommand::kMeasure) {
    Job job;
    job.kind = JobKind::kMeasure;
    job.source = "stationctl";
    job.part_id = r.part_id;
    job.part_number = part_number(job.part_id);
    log(Priority::kNotice, "control: measure (part '" + job.part_id + "') from " + who);
    return submit(std::move(job), std::chrono::seconds(120));
  }
  // The other commands change something: each is logged with who asked, then queued.
  const auto queue = [&](JobKind kind, std::string what, std::chrono::seconds timeout) {
    Job job;
    job.kind = kind;
    job.source = "stationctl";
    job.args = r.args;
    log(Priority::kNotice, "control: " + what + " from " + who);
    return submit(std::move(job), timeout);
  };
  switch (r.command) {
    case ControlCommand::kCalibrate:
      return queue(JobKind::kCalibrate,
                   std::string("calibrate") + (r.args.value("dry_run", false) ? " --dry-run" : "") +
                       (r.args.value("force", false) ? " --force" : ""),
                   std::chrono::seconds(600));
    case ControlCommand::kSnapshot:
      return queue(JobKind::kSnapshot, "snapshot", std::chrono::seconds(120));
    case ControlCommand::kReload:
      return queue(JobKind::kReload, "reload", std::chrono::seconds(120));
    case ControlCommand::kStatus:
    case ControlCommand::kMeasure:
      break;  // answered above
  }
  return error_reply("internal error: control command not dispatched");
}

}  // namespace station::daemon
