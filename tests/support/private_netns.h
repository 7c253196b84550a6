// Private network namespace for tests: their own loopback with extra 127.x addresses.
#pragma once

#include <string>
#include <vector>

namespace station::test_support {

struct NetnsResult {
  bool ok = false;
  std::string reason;  // Why not, for the skip message.
};

// Moves the calling process into a new network namespace (unshare(CLONE_NEWNET); needs root or
// CAP_SYS_ADMIN), brings `lo` up and adds each address (e.g. "127.0.0.2/8") to it with ip(8).
// Call it while the process has one thread only: namespaces belong to threads, so threads started
// before stay outside. Two test processes in their own namespaces share no ports.
NetnsResult enter_private_network_namespace(const std::vector<std::string>& extra_addresses);

}  // namespace station::test_support
