// A command's standard output read as one JSON object, for tests of the programs' --json output.
#pragma once

#include <string>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

namespace station::test_support {

// `out` parsed; an empty object and a test failure (with both streams) if it is not JSON.
inline nlohmann::json stdout_json(const std::string& out, const std::string& err) {
  try {
    return nlohmann::json::parse(out);
  } catch (const nlohmann::json::exception& e) {
    ADD_FAILURE() << "stdout is not one JSON object: " << e.what() << "\n"
                  << out << "\nstderr:\n"
                  << err;
    return nlohmann::json::object();
  }
}

}  // namespace station::test_support
