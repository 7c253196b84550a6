// stationctl status, measure, calibrate, snapshot and reload against a running stationd.
#include "daemon/cmd_online.h"

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <memory>

#include <CLI/CLI.hpp>
#include <nlohmann/json.hpp>

#include "daemon/cmd_measure.h"
#include "daemon/control_socket.h"
#include "measure/result.h"

namespace station::daemon {
namespace {

using nlohmann::json;

struct OnlineArgs {
  std::string socket = default_control_socket();
  bool json = false;
};

void add_common(CLI::App* app, OnlineArgs& args) {
  app->add_option("--socket", args.socket, "stationd's control socket")
      ->capture_default_str()
      ->type_name("PATH");
  app->add_flag("--json", args.json, "print stationd's reply as one JSON object");
}

// One request; a reply with "ok": false is printed and gives exit 1.
json ask(const std::string& socket, const json& request, std::chrono::seconds timeout) {
  ControlClient client(socket);
  return client.request(request, timeout);
}

int refused(const json& reply, bool as_json, std::ostream& out, std::ostream& err) {
  if (as_json) out << reply.dump() << "\n";
  err << "stationctl: stationd: " << reply.value("error", std::string("refused without a reason"))
      << "\n";
  return kExitFailure;
}

std::string text(const json& j, const char* key) {
  if (!j.contains(key) || j[key].is_null()) return "-";
  if (j[key].is_string()) return j[key].get<std::string>();
  return j[key].dump();
}

std::string mm(const json& j, const char* key) {
  if (!j.contains(key) || !j[key].is_number()) return "-";
  char s[32];
  std::snprintf(s, sizeof s, "%.4f", j[key].get<double>());
  return s;
}

void print_status(const json& s, std::ostream& out) {
  out << "state        " << text(s, "state");
  if (s.value("state", "") == "fault" && s.contains("fault")) {
    out << " (fault " << text(s["fault"], "code") << " " << text(s["fault"], "name") << ": "
        << text(s["fault"], "message") << ")";
  }
  out << "\n";
  if (s.contains("calibration")) {
    const json& c = s["calibration"];
    out << "calibration  " << text(c, "file");
    if (s.value("calibrated", false)) {
      out << " (created " << text(c, "created") << ")\n";
    } else {
      out << ": not calibrated: " << text(c, "problem") << "\n";
    }
  }
  if (s.contains("last_result") && s["last_result"].is_object()) {
    const json& r = s["last_result"];
    out << "last result  id " << text(r, "measurement_id") << " part '" << text(r, "part_id")
        << "': " << mm(r, "diameter_mm") << " mm +- " << mm(r, "uncertainty_mm") << " "
        << text(r, "decision");
    if (r.value("decision", "") == "invalid") out << " (" << text(r, "reason") << ")";
    out << "\n";
  } else {
    out << "last result  none since start (last stored id " << text(s, "last_measurement_id")
        << ")\n";
  }
  if (s.contains("counters")) {
    const json& c = s["counters"];
    out << "measurements " << text(c, "measurements") << " (" << text(c, "invalid_results")
        << " invalid, " << text(c, "capture_failures") << " capture failures, "
        << text(c, "refused_requests") << " requests refused)\n";
  }
  if (s.contains("plc")) {
    const json& p = s["plc"];
    out << "plc          " << text(p, "triggers") << " triggers, " << text(p, "refused_triggers")
        << " refused, " << text(p, "result_acks") << " result acks";
    if (s.contains("modbus")) {
      out << "; Modbus port " << text(s["modbus"], "port") << ", " << text(s["modbus"], "clients")
          << " clients, " << text(s["modbus"], "requests") << " requests";
    }
    out << "\n";
  }
  out << "results      " << text(s, "results_database") << "\n";
  if (s.contains("uptime_s") && s["uptime_s"].is_number()) {
    char line[64];
    std::snprintf(line, sizeof line, "uptime       %.0f s\n", s["uptime_s"].get<double>());
    out << line;
  }
}

}  // namespace

std::string default_control_socket() {
  const char* env = std::getenv("STATIOND_SOCKET");
  return env && *env ? env : "/run/stationd/control.sock";
}

json measure_request(const std::string& part_id) {
  json request = {{"command", "measure"}};
  if (!part_id.empty()) request["part_id"] = part_id;
  return request;
}

int run_online_measure(const std::string& socket, const std::string& part_id, bool as_json,
                       std::ostream& out, std::ostream& err) {
  const json request = measure_request(part_id);
  json reply;
  try {
    reply = ask(socket, request, kJobReplyTimeout);
  } catch (const ControlError& e) {
    throw ControlError(std::string(e.what()) +
                       "; to measure from files instead, give --calib C.yaml --images L.png R.png");
  }
  if (!reply.value("ok", false)) return refused(reply, as_json, out, err);
  const measure::Result result = reply.at("result").get<measure::Result>();
  if (as_json) {
    out << reply.at("result").dump() << "\n";
  } else {
    print_result(result, out);
    out << "measurement  " << result.measurement_id << " (part '" << result.part_id << "', "
        << result.cycle_time_ms << " ms)\n";
  }
  out.flush();
  if (!result.valid()) {
    err << "stationctl: no valid measurement: " << result.reason << "\n";
    return kExitInvalidMeasurement;
  }
  return kExitOk;
}

int run_online_calibrate(const std::string& socket, bool dry_run, bool force, bool as_json,
                         std::ostream& out, std::ostream& err) {
  json reply;
  try {
    reply = ask(socket, {{"command", "calibrate"}, {"dry_run", dry_run}, {"force", force}},
                std::chrono::seconds(630));
  } catch (const ControlError& e) {
    throw ControlError(std::string(e.what()) +
                       "; to calibrate from files instead, give --points FILE.csv or --images "
                       "L.png R.png --target T.yaml");
  }
  if (as_json) {
    out << reply.dump() << "\n";
  } else if (reply.contains("report")) {
    const json& report = reply["report"];
    for (const json& c : report.value("cameras", json::array())) {
      char line[256];
      std::snprintf(
          line, sizeof line, "%-6s       RMS %.4f px over %s points\n", text(c, "name").c_str(),
          c.contains("rms_px") && c["rms_px"].is_number() ? c["rms_px"].get<double>() : NAN,
          text(c, "n_points").c_str());
      out << line;
    }
    if (report.contains("stereo") && report["stereo"].is_object()) {
      out << "rig          baseline " << mm(report["stereo"], "baseline_mm") << " mm, epipolar RMS "
          << mm(report["stereo"], "epipolar_rms_px") << " px\n";
    }
    out << "change       "
        << (reply["change_mm"].is_number() ? mm(reply, "change_mm") + " mm"
                                           : std::string("no current calibration"))
        << "\n";
    for (const json& path : reply.value("overlays", json::array())) {
      out << "overlay      " << path.get<std::string>() << "\n";
    }
    if (reply.value("saved", false)) {
      out << "saved        " << text(reply, "saved_to") << " (the previous file kept as .bak), "
          << "and loaded\n";
    } else if (reply.value("ok", false)) {
      out << "saved        nothing (--dry-run)\n";
    }
  }
  out.flush();
  if (!reply.value("ok", false)) {
    err << "stationctl: stationd: " << reply.value("error", std::string("calibration refused"))
        << "\n";
    return kExitFailure;
  }
  return kExitOk;
}

Command add_status_command(CLI::App& parent) {
  auto args = std::make_shared<OnlineArgs>();
  CLI::App* app =
      parent.add_subcommand("status", "Show stationd's state, calibration and last result");
  add_common(app, *args);
  return {app, [args](std::ostream& out, std::ostream& err) {
            const json reply = ask(args->socket, {{"command", "status"}}, std::chrono::seconds(10));
            if (!reply.value("ok", false)) return refused(reply, args->json, out, err);
            if (args->json) {
              out << reply.dump() << "\n";
            } else {
              print_status(reply, out);
            }
            return kExitOk;
          }};
}

Command add_snapshot_command(CLI::App& parent) {
  auto args = std::make_shared<OnlineArgs>();
  auto dir = std::make_shared<std::string>();
  CLI::App* app = parent.add_subcommand(
      "snapshot", "Capture the cameras' frames now (laser on and off) and write them as PNG");
  add_common(app, *args);
  app->add_option("--dir", *dir,
                  "directory stationd writes into (it must be writable by stationd) [default: "
                  "snapshots/<time> beside the result database]")
      ->type_name("DIR");
  return {app, [args, dir](std::ostream& out, std::ostream& err) {
            json request = {{"command", "snapshot"}};
            if (!dir->empty()) request["dir"] = std::filesystem::absolute(*dir).string();
            const json reply = ask(args->socket, request, kJobReplyTimeout);
            if (!reply.value("ok", false)) return refused(reply, args->json, out, err);
            if (args->json) {
              out << reply.dump() << "\n";
            } else {
              for (const json& f : reply.value("files", json::array()))
                out << "wrote " << f.get<std::string>() << "\n";
            }
            return kExitOk;
          }};
}

Command add_reload_command(CLI::App& parent) {
  auto args = std::make_shared<OnlineArgs>();
  CLI::App* app = parent.add_subcommand(
      "reload", "Make stationd read its configuration and calibration again (as SIGHUP does)");
  add_common(app, *args);
  return {app, [args](std::ostream& out, std::ostream& err) {
            const json reply = ask(args->socket, {{"command", "reload"}}, kJobReplyTimeout);
            if (!reply.value("ok", false)) return refused(reply, args->json, out, err);
            if (args->json) {
              out << reply.dump() << "\n";
            } else {
              out << "reloaded; applied: " << reply.value("applied", json::array()).dump()
                  << "; need a restart: " << reply.value("need_restart", json::array()).dump()
                  << "\n";
            }
            return kExitOk;
          }};
}

}  // namespace station::daemon
