// Fuzz target: the control socket's request lines, daemon::answer_control_line, which
// ControlServer calls for every line a client sends, with a handler that checks requests as
// Station::handle_control does (daemon/station_control.cpp) but queues nothing.
//
// Input: the bytes a client sends on one connection. They are cut into lines as
// ControlServer's reader does: at each '\n', a rest longer than the line limit is refused, and a
// last line without '\n' is answered when the client shuts its side down.
#include <cstddef>
#include <cstdint>
#include <stdexcept>
#include <string>
#include <string_view>

#include <nlohmann/json.hpp>

#include "daemon/control_socket.h"
#include "fuzz/fuzz_support.h"

namespace {

using nlohmann::json;
using station::daemon::PeerCredentials;
using station::fuzz::fail;

// Small, so that short inputs reach the refusal of a long line too.
constexpr std::size_t kMaxLineBytes = 512;

json error_reply(const std::string& message) { return {{"ok", false}, {"error", message}}; }

// The checks of Station::handle_control, in its order; an accepted request is echoed back, so
// that what the client sent is encoded into a reply as the station's status and errors are.
json handle(const json& request, const PeerCredentials& peer) {
  if (!request.is_object() || !request.contains("command") || !request["command"].is_string())
    return error_reply("a request is a JSON object with a \"command\" string");
  const std::string command = request["command"].get<std::string>();
  if (command == "status") return {{"ok", true}, {"uid", peer.uid}};
  if (command == "measure") {
    if (request.contains("part_id") &&
        (!request["part_id"].is_string() || request["part_id"].get<std::string>().size() > 64))
      return error_reply("part_id must be a string of at most 64 characters");
    return {{"ok", true}, {"part_id", request.value("part_id", std::string())}};
  }
  for (const char* key : {"dry_run", "force"}) {
    if (request.contains(key) && !request[key].is_boolean())
      return error_reply(std::string(key) + " must be true or false");
  }
  if (request.contains("dir") && !request["dir"].is_string())
    return error_reply("dir must be a string");
  if (command == "calibrate" || command == "snapshot" || command == "reload")
    return {{"ok", true}, {"request", request}};
  // A handler that fails: the server must turn the exception into a reply.
  if (command == "throw") throw std::runtime_error("refused: " + request.dump());
  return error_reply("unknown command '" + command + "'");
}

// One reply line: a JSON object with a boolean "ok", then '\n' and nothing more.
void check_reply(const std::string& reply) {
  if (reply.empty() || reply.back() != '\n' || reply.find('\n') != reply.size() - 1)
    fail("a control reply is not exactly one line: " + reply);
  json j;
  try {
    j = json::parse(reply);
  } catch (const json::exception& e) {
    fail(std::string("a control reply is not JSON (") + e.what() + "): " + reply);
  }
  if (!j.is_object() || !j.contains("ok") || !j["ok"].is_boolean())
    fail("a control reply has no boolean \"ok\": " + reply);
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  std::string pending(reinterpret_cast<const char*>(data), size);
  const PeerCredentials peer{1234, 1000, 1000};
  int request_number = 0;
  const auto answer = [&](std::string line) {
    const station::daemon::ControlAnswer a = station::daemon::answer_control_line(
        std::move(line), request_number, handle, peer, kMaxLineBytes);
    if (!a.reply.empty()) check_reply(a.reply);
    if (a.reply.empty() && !a.keep_open) fail("a connection closed without a reply");
    return a.keep_open;
  };
  std::size_t newline;
  while ((newline = pending.find('\n')) != std::string::npos) {
    std::string line = pending.substr(0, newline);
    pending.erase(0, newline + 1);
    if (!answer(std::move(line))) return 0;
  }
  // A rest over the limit is refused (the server closes the connection after it), and a last
  // line without '\n' is answered as the client shuts down: either way one more answer.
  if (!pending.empty()) answer(std::move(pending));
  return 0;
}
