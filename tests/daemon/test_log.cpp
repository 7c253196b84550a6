// stationd's logging: sd-daemon prefixes, one line per call from several threads, the
// JOURNAL_STREAM check, and structured entries sent to a journal socket of the test's own.
#include <fcntl.h>
#include <sched.h>
#include <sys/mount.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/un.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <map>
#include <regex>
#include <set>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include <gtest/gtest.h>

#include "daemon/log.h"
#include "tests/support/files.h"

namespace station::daemon {
namespace {

std::string temp_dir() {
  const std::string dir = ::testing::TempDir() + "/station_log_" + std::to_string(getpid());
  std::filesystem::create_directories(dir);
  return dir;
}

using test_support::read_text;

// Points stderr at a file for the lifetime of the object (JOURNAL_STREAM is cleared meanwhile).
class StderrToFile {
 public:
  StderrToFile() : path_(temp_dir() + "/stderr.txt") {
    ::fflush(stderr);
    saved_ = ::dup(STDERR_FILENO);
    const int fd = ::open(path_.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0600);
    ::dup2(fd, STDERR_FILENO);
    ::close(fd);
    ::unsetenv("JOURNAL_STREAM");
  }
  ~StderrToFile() {
    ::dup2(saved_, STDERR_FILENO);
    ::close(saved_);
    ::unsetenv("JOURNAL_STREAM");
  }
  std::string text() const { return read_text(path_); }
  // "DEVICE:INODE" of the file stderr now is, as systemd puts it into JOURNAL_STREAM.
  std::string stream_id(long long inode_offset = 0) const {
    struct stat st {};
    ::fstat(STDERR_FILENO, &st);
    return std::to_string(st.st_dev) + ":" + std::to_string(st.st_ino + inode_offset);
  }

 private:
  std::string path_;
  int saved_ = -1;
};

TEST(Log, EachPriorityGetsItsSdDaemonPrefix) {
  StderrToFile capture;
  log(Priority::kErr, "camera left lost");
  log(Priority::kWarning, "calibration is 40 days old");
  log(Priority::kNotice, "reloaded");
  log(Priority::kInfo, "measurement 17: 24.998 mm, pass");
  log(Priority::kDebug, "stripe: 1210 points");
  EXPECT_EQ(capture.text(),
            "<3>camera left lost\n<4>calibration is 40 days old\n<5>reloaded\n"
            "<6>measurement 17: 24.998 mm, pass\n<7>stripe: 1210 points\n");
}

TEST(Log, LineBreaksInAMessageDoNotStartNewLines) {
  StderrToFile capture;
  log(Priority::kErr, "config error:\nline 3\r\nline 4");
  EXPECT_EQ(capture.text(), "<3>config error: line 3  line 4\n");
}

TEST(Log, LinesFromSeveralThreadsNeverInterleave) {
  // Lines longer than PIPE_BUF (4096) into a pipe: without serialisation the kernel may split
  // one write and interleave another thread's bytes.
  constexpr int kThreads = 8;
  constexpr int kLinesPerThread = 100;
  constexpr std::size_t kPadding = 9000;
  int fds[2];
  ASSERT_EQ(::pipe2(fds, O_CLOEXEC), 0);
  ::fflush(stderr);
  const int saved = ::dup(STDERR_FILENO);
  ::dup2(fds[1], STDERR_FILENO);
  ::close(fds[1]);
  std::string received;
  std::thread reader([&] {
    char buffer[65536];
    ssize_t k;
    while ((k = ::read(fds[0], buffer, sizeof buffer)) > 0) received.append(buffer, k);
  });
  std::vector<std::thread> writers;
  for (int t = 0; t < kThreads; ++t) {
    writers.emplace_back([t] {
      const std::string padding(kPadding, static_cast<char>('a' + t));
      for (int n = 0; n < kLinesPerThread; ++n)
        log(Priority::kInfo,
            "thread " + std::to_string(t) + " line " + std::to_string(n) + " " + padding);
    });
  }
  for (auto& w : writers) w.join();
  ::dup2(saved, STDERR_FILENO);  // closes the pipe's last write end: the reader sees EOF
  ::close(saved);
  reader.join();
  ::close(fds[0]);

  // The fixed part is matched on its own: std::regex recurses per character of a long match.
  const std::regex head(R"(<6>thread (\d) line (\d+) )");
  std::set<std::pair<int, int>> seen;
  std::istringstream lines(received);
  std::string line;
  int count = 0;
  while (std::getline(lines, line)) {
    ++count;
    ASSERT_GT(line.size(), kPadding) << "line " << count << " is cut short";
    const std::string fixed = line.substr(0, line.size() - kPadding);
    std::smatch m;
    ASSERT_TRUE(std::regex_match(fixed, m, head)) << "line " << count << " is mixed up";
    const int t = std::stoi(m[1]);
    ASSERT_EQ(line.find_first_not_of(static_cast<char>('a' + t), fixed.size()), std::string::npos)
        << "line " << count << " holds another thread's bytes";
    seen.insert({t, std::stoi(m[2])});
  }
  EXPECT_EQ(count, kThreads * kLinesPerThread);
  EXPECT_EQ(seen.size(), static_cast<std::size_t>(kThreads * kLinesPerThread));
}

TEST(Log, JournalAttachedOnlyWhenJournalStreamNamesStderr) {
  StderrToFile capture;
  EXPECT_FALSE(journal_attached()) << "JOURNAL_STREAM unset";
  ::setenv("JOURNAL_STREAM", capture.stream_id().c_str(), 1);
  EXPECT_TRUE(journal_attached());
  // Inherited by a child whose stderr went elsewhere: not the journal any more.
  ::setenv("JOURNAL_STREAM", capture.stream_id(1).c_str(), 1);
  EXPECT_FALSE(journal_attached());
  for (const char* bad : {"", "garbage", "12", "12:", ":34", "1:2:3", "1:2x"}) {
    ::setenv("JOURNAL_STREAM", bad, 1);
    EXPECT_FALSE(journal_attached()) << "JOURNAL_STREAM=" << bad;
  }
}

TEST(Log, FieldsWithoutTheJournalGiveTheSameLine) {
  StderrToFile capture;
  log_fields(Priority::kNotice, "measurement 18: 25.010 mm, pass",
             {{"MEASUREMENT_ID", "18"}, {"PART_ID", "A-77"}});
  EXPECT_EQ(capture.text(), "<5>measurement 18: 25.010 mm, pass\n");
}

TEST(Log, FieldsFallBackToStderrWhenTheJournalIsNotThere) {
  if (std::filesystem::exists("/run/systemd/journal/socket"))
    GTEST_SKIP() << "a journal runs here (/run/systemd/journal/socket); the private-journal test "
                    "covers the journal side";
  StderrToFile capture;
  ::setenv("JOURNAL_STREAM", capture.stream_id().c_str(), 1);
  ASSERT_TRUE(journal_attached());
  log_fields(Priority::kWarning, "camera right: 3 frames lost", {{"CAMERA", "right"}});
  EXPECT_EQ(capture.text(), "<4>camera right: 3 frames lost\n");
}

// The journal's native protocol: "NAME=value\n" per field, or for a value with a line break
// "NAME\n" + 64-bit little-endian length + value + "\n".
std::map<std::string, std::string> parse_native(const std::string& datagram) {
  std::map<std::string, std::string> fields;
  std::size_t i = 0;
  while (i < datagram.size()) {
    const std::size_t end = datagram.find('\n', i);
    if (end == std::string::npos) break;
    const std::string head = datagram.substr(i, end - i);
    const std::size_t eq = head.find('=');
    if (eq != std::string::npos) {
      fields[head.substr(0, eq)] = head.substr(eq + 1);
      i = end + 1;
    } else {
      std::uint64_t length = 0;
      std::memcpy(&length, datagram.data() + end + 1, sizeof length);
      fields[head] = datagram.substr(end + 1 + sizeof length, length);
      i = end + 1 + sizeof length + length + 1;
    }
  }
  return fields;
}

// In a child process with a private mount namespace and a tmpfs on /run, binds the journal's
// socket path itself, sends one entry with log_fields and returns what arrived ("DATA..."), or
// "SKIP ..." / "ERROR ..."; stderr goes to `stderr_path`.
std::string journal_child(const std::string& stderr_path) {
  if (::unshare(CLONE_NEWNS) != 0)
    return std::string("SKIP unshare(CLONE_NEWNS): ") + std::strerror(errno);
  if (::mount(nullptr, "/", nullptr, MS_REC | MS_PRIVATE, nullptr) != 0 ||
      ::mount("tmpfs", "/run", "tmpfs", 0, "mode=0755") != 0)
    return std::string("SKIP mount tmpfs on /run: ") + std::strerror(errno);
  std::filesystem::create_directories("/run/systemd/journal");
  const int sock = ::socket(AF_UNIX, SOCK_DGRAM | SOCK_CLOEXEC, 0);
  sockaddr_un address{};
  address.sun_family = AF_UNIX;
  std::strcpy(address.sun_path, "/run/systemd/journal/socket");
  if (::bind(sock, reinterpret_cast<sockaddr*>(&address), sizeof address) != 0)
    return std::string("ERROR bind: ") + std::strerror(errno);
  const int fd = ::open(stderr_path.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0600);
  ::dup2(fd, STDERR_FILENO);
  struct stat st {};
  ::fstat(STDERR_FILENO, &st);
  ::setenv("JOURNAL_STREAM", (std::to_string(st.st_dev) + ":" + std::to_string(st.st_ino)).c_str(),
           1);
  if (!journal_attached()) return "ERROR journal_attached() is false";
  log_fields(
      Priority::kNotice, "measurement 19: 24.990 mm, pass",
      {{"MEASUREMENT_ID", "19"}, {"part_id", "B-12"}, {"_PID", "1"}, {"note", "two\nlines"}});
  timeval tv{5, 0};
  ::setsockopt(sock, SOL_SOCKET, SO_RCVTIMEO, &tv, sizeof tv);
  std::string datagram(65536, '\0');
  const ssize_t k = ::recv(sock, datagram.data(), datagram.size(), 0);
  if (k < 0)
    return std::string("ERROR nothing reached the journal socket: ") + std::strerror(errno);
  datagram.resize(static_cast<std::size_t>(k));
  return "DATA" + datagram;
}

TEST(Log, FieldsGoToTheJournalOnlyWhenStderrIsTheJournal) {
  const std::string stderr_path = temp_dir() + "/journal_child_stderr.txt";
  int fds[2];
  ASSERT_EQ(::pipe(fds), 0);
  const pid_t pid = ::fork();
  ASSERT_GE(pid, 0);
  if (pid == 0) {
    ::close(fds[0]);
    const std::string text = journal_child(stderr_path);
    [[maybe_unused]] const ssize_t written = ::write(fds[1], text.data(), text.size());
    ::_exit(0);
  }
  ::close(fds[1]);
  std::string result;
  char buffer[65536];
  ssize_t k;
  while ((k = ::read(fds[0], buffer, sizeof buffer)) > 0) result.append(buffer, k);
  ::close(fds[0]);
  int status = 0;
  ::waitpid(pid, &status, 0);
  if (result.rfind("SKIP ", 0) == 0)
    GTEST_SKIP() << "needs a private mount namespace (root or CAP_SYS_ADMIN): " << result;
  ASSERT_EQ(result.rfind("DATA", 0), 0u) << result;

  const auto fields = parse_native(result.substr(4));
  EXPECT_EQ(fields.at("MESSAGE"), "measurement 19: 24.990 mm, pass");
  EXPECT_EQ(fields.at("PRIORITY"), "5");
  EXPECT_EQ(fields.at("SYSLOG_IDENTIFIER"), "daemon_test_log");
  EXPECT_EQ(fields.at("MEASUREMENT_ID"), "19");
  EXPECT_EQ(fields.at("PART_ID"), "B-12") << "names are upper-cased";
  EXPECT_EQ(fields.at("PID"), "1") << "a leading '_' (journald's trusted fields) is dropped";
  EXPECT_EQ(fields.count("_PID"), 0u);
  EXPECT_EQ(fields.at("NOTE"), "two\nlines");
  EXPECT_EQ(fields.count("CODE_FILE"), 0u) << "the location would always be log.cpp";
  EXPECT_EQ(read_text(stderr_path), "") << "the entry went to stderr as well";
}

}  // namespace
}  // namespace station::daemon
