// stationd's log: sd-daemon prefixed lines on stderr, structured fields when stderr is the journal.
#pragma once

#include <string>
#include <string_view>
#include <utility>
#include <vector>

namespace station::daemon {

// The syslog priorities that sd-daemon(3) prefixes carry ("<3>" .. "<7>").
enum class Priority { kErr = 3, kWarning = 4, kNotice = 5, kInfo = 6, kDebug = 7 };

// Writes "<N>message\n" to stderr with one write(2), safe to call from any thread. Line breaks
// inside the message become spaces, so that one event stays one line (and one journal entry).
void log(Priority priority, std::string_view message);

// The same line on stderr; when stderr is the journal (journal_attached()), the entry goes to the
// journal instead, through sd_journal_sendv, with MESSAGE, PRIORITY, SYSLOG_IDENTIFIER and the
// given fields ("MEASUREMENT_ID", "PART_ID", ...), and not to stderr as well. Field names are
// upper-cased, characters other than A-Z, 0-9 and '_' become '_', and a leading '_' (reserved for
// journald's trusted fields) is dropped. If the journal refuses the entry, the line goes to
// stderr after all.
void log_fields(Priority priority, std::string_view message,
                const std::vector<std::pair<std::string, std::string>>& fields);

// True when $JOURNAL_STREAM ("DEVICE:INODE", set by systemd) names the file that stderr is.
bool journal_attached();

}  // namespace station::daemon
