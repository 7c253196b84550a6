// A GoogleTest environment that moves the test process into a private network namespace before
// the first test, for the tests that run fake GigE Vision cameras on extra loopback addresses.
#pragma once

#include <cstdio>
#include <string>
#include <utility>
#include <vector>

#include <gtest/gtest.h>

#include "tests/support/private_netns.h"

namespace station::test_support {

class PrivateNetworkEnvironment : public ::testing::Environment {
 public:
  PrivateNetworkEnvironment(std::vector<std::string> addresses, std::string note_if_absent)
      : addresses_(std::move(addresses)), note_(std::move(note_if_absent)) {}
  // Runs before any test, while the process has one thread (Aravis and OpenCV start theirs
  // later, and namespaces belong to threads).
  void SetUp() override {
    result_ = enter_private_network_namespace(addresses_);
    if (!result_.ok && !note_.empty()) {
      std::fprintf(stderr, "[  NOTE    ] no private network namespace (%s): %s\n",
                   result_.reason.c_str(), note_.c_str());
    }
  }
  // Whether the namespace and its addresses are there (valid once the tests run), and why not.
  bool ok() const { return result_.ok; }
  const std::string& reason() const { return result_.reason; }

 private:
  std::vector<std::string> addresses_;
  std::string note_;
  NetnsResult result_;
};

// Registers the environment (GoogleTest owns it) with the loopback addresses to add, e.g.
// "127.0.0.2/8", and a note to print if the namespace cannot be had ("" for none).
inline const PrivateNetworkEnvironment* add_private_network_environment(
    std::vector<std::string> addresses, std::string note_if_absent = "") {
  auto* env = new PrivateNetworkEnvironment(std::move(addresses), std::move(note_if_absent));
  ::testing::AddGlobalTestEnvironment(env);
  return env;
}

}  // namespace station::test_support
