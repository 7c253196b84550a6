// Logging for stationd: sd-daemon prefixed lines on stderr, structured entries to the journal.
#define SD_JOURNAL_SUPPRESS_LOCATION  // the location would always be this file, which helps no one
#include "daemon/log.h"

#include <sys/stat.h>
#include <sys/uio.h>
#include <unistd.h>

#include <cerrno>
#include <cstdio>
#include <cstdlib>
#include <mutex>

#include <systemd/sd-journal.h>

namespace station::daemon {
namespace {

constexpr const char* kJournalSocket = "/run/systemd/journal/socket";

// Serialises the writes, so that lines from several threads never interleave even where one
// write(2) is not atomic (a terminal, a file, more than PIPE_BUF bytes into a pipe).
std::mutex& stderr_mutex() {
  static std::mutex mutex;
  return mutex;
}

std::string format_line(Priority priority, std::string_view message) {
  std::string line;
  line.reserve(message.size() + 5);
  line += '<';
  line += static_cast<char>('0' + static_cast<int>(priority));
  line += '>';
  for (const char c : message) line += (c == '\n' || c == '\r') ? ' ' : c;
  line += '\n';
  return line;
}

void write_stderr(const std::string& line) {
  const std::lock_guard lock(stderr_mutex());
  std::size_t done = 0;
  while (done < line.size()) {
    const ssize_t k = ::write(STDERR_FILENO, line.data() + done, line.size() - done);
    if (k < 0 && errno == EINTR) continue;
    if (k <= 0) return;  // nowhere left to report a failing stderr
    done += static_cast<std::size_t>(k);
  }
}

std::string journal_field_name(std::string_view name) {
  std::string out;
  for (const char c : name) {
    if (c >= 'a' && c <= 'z') {
      out += static_cast<char>(c - 'a' + 'A');
    } else if ((c >= 'A' && c <= 'Z') || (c >= '0' && c <= '9')) {
      out += c;
    } else {
      out += '_';
    }
  }
  const auto first = out.find_first_not_of('_');
  out.erase(0, first == std::string::npos ? out.size() : first);
  if (!out.empty() && out[0] >= '0' && out[0] <= '9') out.insert(0, "F_");  // must start A-Z
  if (out.size() > 64) out.resize(64);  // journald's limit on field names
  return out;
}

bool send_to_journal(Priority priority, std::string_view message,
                     const std::vector<std::pair<std::string, std::string>>& fields) {
  std::vector<std::string> entries;
  entries.reserve(fields.size() + 3);
  entries.push_back("MESSAGE=" + std::string(message));
  entries.push_back("PRIORITY=" + std::to_string(static_cast<int>(priority)));
  // Native entries carry no identifier of their own; this keeps `journalctl -t stationd` whole.
  entries.push_back(std::string("SYSLOG_IDENTIFIER=") + program_invocation_short_name);
  for (const auto& [name, value] : fields) {
    const std::string field = journal_field_name(name);
    if (field.empty() || field == "MESSAGE" || field == "PRIORITY" || field == "SYSLOG_IDENTIFIER")
      continue;
    entries.push_back(field + "=" + value);
  }
  std::vector<iovec> iov(entries.size());
  for (std::size_t i = 0; i < entries.size(); ++i) {
    iov[i].iov_base = entries[i].data();
    iov[i].iov_len = entries[i].size();
  }
  return sd_journal_sendv(iov.data(), static_cast<int>(iov.size())) >= 0;
}

}  // namespace

void log(Priority priority, std::string_view message) {
  write_stderr(format_line(priority, message));
}

void log_fields(Priority priority, std::string_view message,
                const std::vector<std::pair<std::string, std::string>>& fields) {
  // sd_journal_sendv() reports success when the journal's socket is missing, and drops the entry.
  if (journal_attached() && ::access(kJournalSocket, F_OK) == 0 &&
      send_to_journal(priority, message, fields))
    return;
  write_stderr(format_line(priority, message));
}

bool journal_attached() {
  const char* stream = std::getenv("JOURNAL_STREAM");
  if (!stream || !*stream) return false;
  unsigned long long device = 0, inode = 0;
  char rest = 0;
  if (std::sscanf(stream, "%llu:%llu%c", &device, &inode, &rest) != 2) return false;
  struct stat st {};
  if (::fstat(STDERR_FILENO, &st) != 0) return false;
  return static_cast<unsigned long long>(st.st_dev) == device &&
         static_cast<unsigned long long>(st.st_ino) == inode;
}

}  // namespace station::daemon
