// write_file_atomic: the target holds the old file or the whole new one, and
// a failure leaves neither a partial target nor a temporary.
#include "platform/core/atomic_file.hpp"

#include <gtest/gtest.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

namespace rivermap {
namespace {

namespace fs = std::filesystem;

class AtomicFile : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() /
           ("rivermap_atomic_file_" + std::to_string(::getpid()) + "_" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::remove_all(dir_);
    fs::create_directories(dir_);
  }
  void TearDown() override { fs::remove_all(dir_); }
  std::string path(const std::string& name) const { return (dir_ / name).string(); }
  std::vector<std::string> names() const {
    std::vector<std::string> out;
    for (const auto& e : fs::directory_iterator(dir_)) out.push_back(e.path().filename().string());
    return out;
  }
  static std::string slurp(const std::string& p) {
    std::ifstream f(p, std::ios::binary);
    std::ostringstream s;
    s << f.rdbuf();
    return s.str();
  }
  fs::path dir_;
};

TEST_F(AtomicFile, ReplacesTheWholeFileAndLeavesNoTemporary) {
  ASSERT_TRUE(write_file_atomic(path("a.txt"), "first, longer content").is_ok());
  ASSERT_TRUE(write_file_atomic(path("a.txt"), "second").is_ok());
  EXPECT_EQ(slurp(path("a.txt")), "second");
  ASSERT_TRUE(write_file_atomic(path("empty.txt"), "").is_ok());
  EXPECT_EQ(fs::file_size(path("empty.txt")), 0u);
  EXPECT_EQ(names().size(), 2u);
}

TEST_F(AtomicFile, AStreamedFileIsWrittenWhole) {
  const std::string big(3 << 20, 'x');  // past any stream buffer
  ASSERT_TRUE(write_file_atomic(path("b.bin"), [&](std::ostream& out) {
                out << "head\n" << big;
                return true;
              }).is_ok());
  EXPECT_EQ(fs::file_size(path("b.bin")), 5u + big.size());
  EXPECT_EQ(names(), std::vector<std::string>{"b.bin"});
}

TEST_F(AtomicFile, AMissingDirectoryIsAnIoErrorNamingThePath) {
  const std::string target = path("no/such/dir/a.txt");
  const Status st = write_file_atomic(target, "x");
  ASSERT_FALSE(st.is_ok());
  EXPECT_EQ(st.code(), ErrorCode::kIo);
  EXPECT_NE(st.message().find(target), std::string::npos) << st.message();
  const Status streamed = write_file_atomic(target, [](std::ostream& out) { return static_cast<bool>(out << "x"); });
  EXPECT_EQ(streamed.code(), ErrorCode::kIo);
  EXPECT_TRUE(names().empty());
}

TEST_F(AtomicFile, AFillThatFailsKeepsTheOldFileAndRemovesTheTemporary) {
  ASSERT_TRUE(write_file_atomic(path("c.ply"), "old").is_ok());
  const Status st = write_file_atomic(path("c.ply"), [](std::ostream& out) {
    out << "ply\nformat binary_little_endian 1.0\n";
    return false;  // half way
  });
  ASSERT_FALSE(st.is_ok());
  EXPECT_NE(st.message().find("(fill)"), std::string::npos) << st.message();
  EXPECT_EQ(slurp(path("c.ply")), "old");
  EXPECT_EQ(names(), std::vector<std::string>{"c.ply"});
}

TEST_F(AtomicFile, ATargetThatIsADirectoryFailsAtTheRename) {
  fs::create_directories(dir_ / "d");
  fs::create_directories(dir_ / "d" / "inside");  // rename() refuses a non-empty directory
  const Status st = write_file_atomic(path("d"), "x");
  ASSERT_FALSE(st.is_ok());
  EXPECT_NE(st.message().find("(rename)"), std::string::npos) << st.message();
  EXPECT_EQ(names(), std::vector<std::string>{"d"});
}

}  // namespace
}  // namespace rivermap
