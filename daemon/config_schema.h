// The schema of stationd's configuration file (private to daemon/config*.cpp): every section and
// key with the reader that checks its value and stores it in the Config.
#pragma once

#include <string>
#include <string_view>
#include <vector>

#include "daemon/config.h"
#include "daemon/config_fields.h"

namespace station::daemon::config_detail {

using ReadFn = void (*)(const Field&, Config&);
struct KeyDef {
  std::string_view name;
  ReadFn read;
  // A --set value for a text key is taken as written unless it is a quoted TOML string, so that
  // `--set cameras.left=21345678` gives the serial number, not an integer.
  bool text = false;
};
struct SectionDef {
  std::string_view name;
  std::vector<KeyDef> keys;
  const KeyDef* find(std::string_view key) const {
    for (const KeyDef& k : keys) {
      if (k.name == key) return &k;
    }
    return nullptr;
  }
};

// Every section and key, in the order the docs give them.
const std::vector<SectionDef>& schema();
const SectionDef* find_section(std::string_view name);
// The cameras' option tables, whose keys are the backends' own (a --set key's third part).
bool is_option_table(std::string_view section, std::string_view key);
// "plc, control, ...", for a message about an unknown section.
std::string section_names();

}  // namespace station::daemon::config_detail
