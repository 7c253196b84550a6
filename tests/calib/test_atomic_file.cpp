// Atomic file replacement: content, backup, failures that leave the old file, stale temporaries,
// and writers killed with SIGKILL mid-write.
#include <fcntl.h>
#include <signal.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>
#include <system_error>
#include <thread>
#include <vector>

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include "calib/atomic_file.h"
#include "calib/error.h"
#include "tests/support/files.h"

namespace station::calib {
namespace {

namespace fs = std::filesystem;
using ::testing::HasSubstr;

class AtomicFileTest : public ::testing::Test {
 protected:
  void TearDown() override {
    std::error_code ec;  // a test may leave the directory read-only
    fs::permissions(dir_.path(), fs::perms::owner_all, fs::perm_options::add, ec);
  }
  std::string file(const std::string& name) const { return dir_.file(name); }

  static std::string read(const std::string& path) { return test_support::read_text(path); }
  static void write(const std::string& path, const std::string& text) {
    test_support::write_text(path, text);
  }
  // Names in the directory that look like temporaries of `name`.
  std::vector<std::string> temporaries(const std::string& name) const {
    std::vector<std::string> out;
    for (const auto& e : fs::directory_iterator(dir_.path())) {
      const std::string n = e.path().filename().string();
      if (n.rfind(name + ".tmp.", 0) == 0) out.push_back(n);
    }
    return out;
  }
  static std::string error_of(const std::string& path, std::string_view bytes,
                              const AtomicWriteOptions& options = {}) {
    try {
      write_file_atomically(path, bytes, options);
    } catch (const CalibError& e) {
      return e.what();
    }
    ADD_FAILURE() << "no error writing " << path;
    return {};
  }
  // A pid that has just exited and been reaped, so no process has it (pids are not reused at
  // once).
  static pid_t dead_pid() {
    const pid_t pid = ::fork();
    if (pid == 0) ::_exit(0);
    ::waitpid(pid, nullptr, 0);
    return pid;
  }

  test_support::TempDir dir_{"atomic-file"};
};

AtomicWriteOptions with_backup() {
  AtomicWriteOptions o;
  o.keep_backup = true;
  o.what = "test file";
  return o;
}

TEST_F(AtomicFileTest, WritesTheBytesAndLeavesNoTemporary) {
  const std::string path = file("a.yaml");
  std::string bytes = "first line\n";
  bytes.push_back('\0');  // binary-safe
  bytes += std::string(100000, 'x');
  write_file_atomically(path, bytes);
  EXPECT_EQ(read(path), bytes);
  EXPECT_TRUE(temporaries("a.yaml").empty());
  EXPECT_FALSE(fs::exists(path + ".bak"));  // nothing to back up

  // The writer form receives the temporary's descriptor.
  write_file_atomically(path, [](int fd) {
    write_all(fd, "one ");
    write_all(fd, "two\n");
  });
  EXPECT_EQ(read(path), "one two\n");
  EXPECT_FALSE(fs::exists(path + ".bak"));  // keep_backup is off by default
}

TEST_F(AtomicFileTest, NewFileModeAndReplacedFileMode) {
  const mode_t mask = ::umask(022);
  ::umask(mask);
  AtomicWriteOptions o;
  o.new_file_mode = 0640;
  const std::string path = file("m.yaml");
  write_file_atomically(path, "x", o);
  struct stat st {};
  ASSERT_EQ(::stat(path.c_str(), &st), 0);
  EXPECT_EQ(st.st_mode & 0777, 0640u & ~mask);
  // A replaced file keeps the mode it had, whatever new_file_mode says.
  ASSERT_EQ(::chmod(path.c_str(), 0600), 0);
  o.new_file_mode = 0666;
  write_file_atomically(path, "y", o);
  ASSERT_EQ(::stat(path.c_str(), &st), 0);
  EXPECT_EQ(st.st_mode & 0777, 0600u);
  EXPECT_EQ(read(path), "y");
}

TEST_F(AtomicFileTest, BackupKeepsThePreviousFile) {
  const std::string path = file("c.yaml");
  write_file_atomically(path, "version 1\n", with_backup());
  EXPECT_FALSE(fs::exists(path + ".bak"));
  write_file_atomically(path, "version 2\n", with_backup());
  EXPECT_EQ(read(path), "version 2\n");
  EXPECT_EQ(read(path + ".bak"), "version 1\n");
  write_file_atomically(path, "version 3\n", with_backup());
  EXPECT_EQ(read(path), "version 3\n");
  EXPECT_EQ(read(path + ".bak"), "version 2\n");  // one generation, the last one
  EXPECT_TRUE(temporaries("c.yaml").empty());
}

TEST_F(AtomicFileTest, ADirectoryOrALinkAtThePathIsRefused) {
  const std::string dir_path = file("d.yaml");
  fs::create_directories(dir_path);
  EXPECT_THAT(error_of(dir_path, "x", with_backup()),
              HasSubstr("cannot save test file " + dir_path +
                        ": it exists and is not a regular "
                        "file"));
  const std::string target = file("target.yaml");
  write(target, "target\n");
  const std::string link = file("link.yaml");
  fs::create_symlink(target, link);
  EXPECT_THAT(error_of(link, "x"), HasSubstr("not a regular file"));
  EXPECT_EQ(read(target), "target\n");
}

TEST_F(AtomicFileTest, AMissingDirectoryNamesThePath) {
  const std::string path = file("no-such-dir/e.yaml");
  const std::string m = error_of(path, "x");
  EXPECT_THAT(m, HasSubstr("cannot save file " + path + ": cannot create a temporary file"));
  EXPECT_THAT(m, HasSubstr("No such file or directory"));
  EXPECT_THAT(m, HasSubstr("the previous file, if any, is unchanged"));
}

TEST_F(AtomicFileTest, AFailedBackupLeavesTheOldFileAndNoTemporary) {
  const std::string path = file("f.yaml");
  write(path, "old\n");
  fs::create_directories(path + ".bak/inside");  // the old backup cannot be replaced
  const std::string m = error_of(path, "new\n", with_backup());
  EXPECT_THAT(m, HasSubstr("cannot keep the previous file as " + path + ".bak"));
  EXPECT_EQ(read(path), "old\n");
  EXPECT_TRUE(temporaries("f.yaml").empty());
}

TEST_F(AtomicFileTest, AFailingWriterLeavesTheOldFileAndNoTemporary) {
  const std::string path = file("g.yaml");
  write(path, "old\n");
  try {
    write_file_atomically(path, [](int fd) {
      write_all(fd, "half of the n");
      throw std::system_error(ENOSPC, std::generic_category(), "write");
    });
    ADD_FAILURE() << "no error";
  } catch (const CalibError& e) {
    EXPECT_THAT(e.what(), HasSubstr("cannot write " + path + ".tmp."));
    EXPECT_THAT(e.what(), HasSubstr("No space left on device"));
  }
  EXPECT_EQ(read(path), "old\n");
  EXPECT_TRUE(temporaries("g.yaml").empty());
  // A writer that throws something else also leaves no temporary.
  EXPECT_THROW(write_file_atomically(path, [](int) { throw std::runtime_error("bug"); }),
               std::runtime_error);
  EXPECT_EQ(read(path), "old\n");
  EXPECT_TRUE(temporaries("g.yaml").empty());
}

TEST_F(AtomicFileTest, AReadOnlyDirectoryLeavesTheOldFile) {
  if (::geteuid() == 0) GTEST_SKIP() << "root writes into read-only directories";
  const std::string path = file("h.yaml");
  write(path, "old\n");
  fs::permissions(dir_.path(), fs::perms::owner_read | fs::perms::owner_exec);
  EXPECT_THAT(error_of(path, "new\n", with_backup()), HasSubstr("Permission denied"));
  fs::permissions(dir_.path(), fs::perms::owner_all);
  EXPECT_EQ(read(path), "old\n");
  EXPECT_TRUE(temporaries("h.yaml").empty());
}

TEST_F(AtomicFileTest, StaleTemporariesOfDeadWritersAreRemoved) {
  const std::string path = file("s.yaml");
  const std::string dead = std::to_string(dead_pid());
  const std::string self = std::to_string(::getpid());
  const std::vector<std::string> stale = {
      "s.yaml.tmp." + dead + ".0",      // this code's name
      "s.yaml.tmp." + dead,             // the name of older versions
      "s.yaml.tmp." + self,             // unnumbered: not from this process
      "s.yaml.tmp." + dead + ".4.bak",  // a backup link not yet renamed
  };
  const std::vector<std::string> kept = {
      "s.yaml.tmp.1.0",              // pid 1 is alive
      "s.yaml.tmp." + self + ".77",  // may be another thread's save in progress
      "s.yaml.tmp.notes",            // not a temporary's name
      "s.yaml.tmp." + dead + ".x",
      "other.yaml.tmp." + dead + ".0",
  };
  for (const auto& n : stale) write(file(n), "torn");
  for (const auto& n : kept) write(file(n), "keep");
  write_file_atomically(path, "new\n");
  EXPECT_EQ(read(path), "new\n");
  for (const auto& n : stale) EXPECT_FALSE(fs::exists(file(n))) << n;
  for (const auto& n : kept) EXPECT_EQ(read(file(n)), "keep") << n;
}

// A child process that saves `path` over and over, alternating two contents, until killed.
pid_t start_saving_child(const std::string& path, const std::string& a, const std::string& b,
                         int ready_fd) {
  const pid_t pid = ::fork();
  if (pid != 0) return pid;
  AtomicWriteOptions o;
  o.keep_backup = true;
  for (unsigned i = 0;; ++i) {
    try {
      write_file_atomically(path, i % 2 == 0 ? b : a, o);
    } catch (...) {
      ::_exit(3);
    }
    if (i == 0) {
      const char c = 'r';
      if (::write(ready_fd, &c, 1) != 1) ::_exit(4);
    }
  }
}

TEST_F(AtomicFileTest, AWriterKilledMidWriteLeavesTheOldFile) {
  const std::string path = file("k.yaml");
  write(path, "old\n");
  int ready[2];
  ASSERT_EQ(::pipe(ready), 0);
  const std::string big(4u << 20, 'n');
  const pid_t pid = ::fork();
  ASSERT_GE(pid, 0);
  if (pid == 0) {
    try {
      write_file_atomically(path, [&](int fd) {
        write_all(fd, std::string_view(big).substr(0, big.size() / 2));
        const char c = 'h';
        if (::write(ready[1], &c, 1) != 1) ::_exit(4);
        ::pause();  // killed here, half written
      });
    } catch (...) {
    }
    ::_exit(3);
  }
  ::close(ready[1]);
  char c = 0;
  ASSERT_EQ(::read(ready[0], &c, 1), 1);
  ::close(ready[0]);
  ASSERT_EQ(::kill(pid, SIGKILL), 0);
  int status = 0;
  ASSERT_EQ(::waitpid(pid, &status, 0), pid);
  ASSERT_TRUE(WIFSIGNALED(status));
  EXPECT_EQ(read(path), "old\n");
  ASSERT_EQ(temporaries("k.yaml").size(), 1u);  // the killed writer's, with half the bytes
  // The next save removes it.
  write_file_atomically(path, "next\n");
  EXPECT_EQ(read(path), "next\n");
  EXPECT_TRUE(temporaries("k.yaml").empty());
}

TEST_F(AtomicFileTest, WritersKilledAtAnyMomentLeaveOldOrNewNeverTorn) {
  const std::string path = file("r.yaml");
  // Distinct, large contents: a torn file would be a mix or a prefix of them.
  const std::string a = "A\n" + std::string(256u << 10, 'a');
  const std::string b = "B\n" + std::string(256u << 10, 'b');
  write(path, a);
  for (int round = 0; round < 6; ++round) {
    int ready[2];
    ASSERT_EQ(::pipe(ready), 0);
    const pid_t pid = start_saving_child(path, a, b, ready[1]);
    ASSERT_GE(pid, 0);
    ::close(ready[1]);
    char c = 0;
    ASSERT_EQ(::read(ready[0], &c, 1), 1) << "the child failed its first save";
    ::close(ready[0]);
    // Kill at a different point of a save each round.
    std::this_thread::sleep_for(std::chrono::microseconds(700 * round + 100));
    ASSERT_EQ(::kill(pid, SIGKILL), 0);
    int status = 0;
    ASSERT_EQ(::waitpid(pid, &status, 0), pid);
    ASSERT_TRUE(WIFSIGNALED(status)) << "the child stopped by itself, status " << status;
    const std::string now = read(path);
    EXPECT_TRUE(now == a || now == b)
        << "round " << round << ": a torn file of " << now.size() << " bytes";
    const std::string bak = read(path + ".bak");
    EXPECT_TRUE(bak == a || bak == b) << "round " << round << ": a torn backup";
  }
  write_file_atomically(path, "done\n");
  EXPECT_TRUE(temporaries("r.yaml").empty());
}

}  // namespace
}  // namespace station::calib
