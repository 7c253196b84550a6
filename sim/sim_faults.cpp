// The fault schedule's text form: "drop@5,stall@10,disconnect@20:500ms,desync@30,blind@40".
#include "sim/sim_faults.h"

#include <charconv>
#include <cmath>
#include <cstdlib>

#include "drivers/error.h"

namespace station::sim {
namespace {

using drivers::DeviceError;
using drivers::ErrorKind;

std::chrono::milliseconds parse_duration(const std::string& item, std::string text) {
  double scale = 1.0;
  if (text.size() > 2 && text.compare(text.size() - 2, 2, "ms") == 0) {
    text.resize(text.size() - 2);
  } else if (text.size() > 1 && text.back() == 's') {
    text.pop_back();
    scale = 1000.0;
  }
  char* end = nullptr;
  const double x = std::strtod(text.c_str(), &end);
  if (text.empty() || end != text.c_str() + text.size() || !(x >= 0.0) || x > 3.6e6) {
    throw DeviceError(ErrorKind::kConfig, "sim",
                      "fault '" + item + "': the outage must be a duration such as 500ms or 2s");
  }
  return std::chrono::milliseconds(static_cast<std::int64_t>(std::llround(x * scale)));
}

}  // namespace

std::string_view to_string(FaultKind kind) {
  switch (kind) {
    case FaultKind::kDrop:
      return "drop";
    case FaultKind::kStall:
      return "stall";
    case FaultKind::kDisconnect:
      return "disconnect";
    case FaultKind::kDesync:
      return "desync";
    case FaultKind::kBlind:
      return "blind";
  }
  return "unknown";
}

std::vector<Fault> parse_faults(std::string_view text) {
  std::vector<Fault> faults;
  while (!text.empty()) {
    const auto comma = text.find(',');
    const std::string item(text.substr(0, comma));
    text = comma == std::string_view::npos ? std::string_view() : text.substr(comma + 1);
    if (item.empty()) continue;
    const auto at = item.find('@');
    if (at == std::string::npos) {
      throw DeviceError(ErrorKind::kConfig, "sim",
                        "fault '" + item +
                            "' is not KIND@FRAME (e.g. drop@5, stall@10, "
                            "disconnect@20:500ms, desync@30, blind@40)");
    }
    const std::string kind = item.substr(0, at);
    std::string rest = item.substr(at + 1);
    Fault fault;
    if (kind == "drop") {
      fault.kind = FaultKind::kDrop;
    } else if (kind == "stall") {
      fault.kind = FaultKind::kStall;
    } else if (kind == "disconnect") {
      fault.kind = FaultKind::kDisconnect;
    } else if (kind == "desync") {
      fault.kind = FaultKind::kDesync;
    } else if (kind == "blind") {
      fault.kind = FaultKind::kBlind;
    } else {
      throw DeviceError(ErrorKind::kConfig, "sim",
                        "fault '" + item + "': unknown kind '" + kind +
                            "' (use drop, stall, disconnect, desync or blind)");
    }
    const auto colon = rest.find(':');
    if (colon != std::string::npos) {
      if (fault.kind != FaultKind::kDisconnect) {
        throw DeviceError(ErrorKind::kConfig, "sim",
                          "fault '" + item + "': only a disconnect takes a duration");
      }
      fault.down = parse_duration(item, rest.substr(colon + 1));
      rest.resize(colon);
    }
    std::uint64_t frame = 0;
    const auto [end, ec] = std::from_chars(rest.data(), rest.data() + rest.size(), frame);
    if (rest.empty() || ec != std::errc() || end != rest.data() + rest.size() || frame == 0) {
      throw DeviceError(ErrorKind::kConfig, "sim",
                        "fault '" + item +
                            "': the frame must be a number from 1 (the camera's "
                            "n-th exposure)");
    }
    fault.frame = frame;
    faults.push_back(fault);
  }
  return faults;
}

std::string to_string(const std::vector<Fault>& faults) {
  std::string text;
  for (const Fault& f : faults) {
    if (!text.empty()) text += ",";
    text += std::string(to_string(f.kind)) + "@" + std::to_string(f.frame);
    if (f.kind == FaultKind::kDisconnect && f.down.count() > 0) {
      text += ":" + std::to_string(f.down.count()) + "ms";
    }
  }
  return text;
}

}  // namespace station::sim
