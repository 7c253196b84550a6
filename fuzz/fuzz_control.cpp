// Fuzz target: the control socket's request lines, daemon::answer_control_line, which
// ControlServer calls for every line a client sends, with a handler that checks requests with
// the station's check_control_request (daemon/control_request.h) but queues nothing.
//
// Input: the bytes a client sends on one connection. They are cut into lines as
// ControlServer's reader does: at each '\n', a rest longer than the line limit is refused, and a
// last line without '\n' is answered when the client shuts its side down.
#include <cstddef>
#include <cstdint>
#include <stdexcept>
#include <string>
#include <string_view>
#include <variant>

#include <nlohmann/json.hpp>

#include "daemon/control_request.h"
#include "daemon/control_socket.h"
#include "fuzz/fuzz_support.h"

namespace {

using nlohmann::json;
using station::daemon::PeerCredentials;
using station::fuzz::fail;

// Small, so that short inputs reach the refusal of a long line too.
constexpr std::size_t kMaxLineBytes = 512;

json error_reply(const std::string& message) { return {{"ok", false}, {"error", message}}; }

// The station's own checks (check_control_request, which Station::handle_control applies); an
// accepted request is echoed back, so that what the client sent is encoded into a reply as the
// station's status and errors are. A "throw" command makes the handler fail: the server must
// turn the exception into a reply.
json handle(const json& request, const PeerCredentials& peer) {
  if (request.is_object() && request.value("command", json()) == "throw") {
    throw std::runtime_error("refused: " + request.dump());
  }
  const auto checked = station::daemon::check_control_request(request);
  if (const auto* problem = std::get_if<std::string>(&checked)) return error_reply(*problem);
  const station::daemon::ControlRequest& r = std::get<station::daemon::ControlRequest>(checked);
  if (r.command == station::daemon::ControlCommand::kStatus)
    return {{"ok", true}, {"uid", peer.uid}};
  return {{"ok", true}, {"part_id", r.part_id}, {"request", r.args}};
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
