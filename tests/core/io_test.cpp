#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>

#include "orbeez/framework/io.h"
#include "test_support.h"

namespace orbeez {
namespace {

TEST(AtomicWrite, WritesWholeFileAndLeavesNoTemporary) {
  const std::string dir = test::make_temp_dir("io");
  const std::string path = dir + "/a.txt";
  write_text_atomic(path, "hello\n");
  std::ifstream in(path);
  std::string line;
  std::getline(in, line);
  EXPECT_EQ(line, "hello");
  int files = 0;
  for (auto& e : std::filesystem::directory_iterator(dir)) files += e.is_regular_file();
  EXPECT_EQ(files, 1);
}

TEST(AtomicWrite, FailureKeepsPreviousContents) {
  const std::string dir = test::make_temp_dir("io");
  const std::string path = dir + "/a.txt";
  write_text_atomic(path, "old");
  EXPECT_THROW(write_file_atomic(path, [](std::ostream& out) {
                 out << "partial";
                 throw std::runtime_error("boom");
               }),
               std::runtime_error);
  std::ifstream in(path);
  std::string s;
  in >> s;
  EXPECT_EQ(s, "old");
  int files = 0;
  for (auto& e : std::filesystem::directory_iterator(dir)) files += e.is_regular_file();
  EXPECT_EQ(files, 1);
}

TEST(AtomicWrite, UnwritableFolderNamesTheProblem) {
  try {
    ensure_writable_dir("/proc/orbeez-not-writable");
    FAIL() << "expected an error";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("output.dir"), std::string::npos) << e.what();
  }
}

TEST(ImageConversion, RgbBgrRoundTrip) {
  sdk::ColorImage rgb(4, 3, 3);
  for (int y = 0; y < 3; ++y)
    for (int x = 0; x < 4; ++x)
      for (int c = 0; c < 3; ++c) rgb.at(x, y, c) = static_cast<std::uint8_t>(10 * x + 40 * y + c);
  cv::Mat bgr = to_bgr_mat(rgb.view());
  EXPECT_EQ(bgr.at<cv::Vec3b>(1, 2)[0], rgb.at(2, 1, 2));
  EXPECT_EQ(bgr.at<cv::Vec3b>(1, 2)[2], rgb.at(2, 1, 0));
  sdk::ColorImage back = from_bgr_mat(bgr);
  ASSERT_EQ(back.size(), rgb.size());
  EXPECT_TRUE(std::equal(back.data(), back.data() + back.size(), rgb.data()));
}

}  // namespace
}  // namespace orbeez
