// Private network namespace: unshare, then ip(8) for the loopback set-up.
#include "tests/support/private_netns.h"

#include <sched.h>

#include <cerrno>
#include <chrono>
#include <cstring>

#include "tests/support/child_process.h"

namespace station::test_support {

NetnsResult enter_private_network_namespace(const std::vector<std::string>& extra_addresses) {
  NetnsResult result;
  const std::string ip = find_program("ip");
  if (ip.empty()) {
    result.reason = "ip(8) not found (Debian package iproute2)";
    return result;
  }
  if (unshare(CLONE_NEWNET) != 0) {
    result.reason = std::string("unshare(CLONE_NEWNET) refused: ") + std::strerror(errno) +
                    " (needs root or CAP_SYS_ADMIN, and namespaces allowed by the container)";
    return result;
  }
  const auto timeout = std::chrono::milliseconds(5000);
  if (run_program({ip, "link", "set", "lo", "up"}, timeout) != 0) {
    result.reason = "ip link set lo up failed in the new namespace";
    return result;
  }
  for (const auto& address : extra_addresses) {
    if (run_program({ip, "addr", "add", address, "dev", "lo"}, timeout) != 0) {
      result.reason = "ip addr add " + address + " dev lo failed";
      return result;
    }
  }
  result.ok = true;
  return result;
}

}  // namespace station::test_support
