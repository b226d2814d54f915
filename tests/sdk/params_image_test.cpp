// ParamSet's typed access and the image value types (strided views, deep copies).
#include <gtest/gtest.h>

#include <cstdint>
#include <stdexcept>
#include <string>
#include <variant>
#include <vector>

#include "orbeez/sdk/image.h"
#include "orbeez/sdk/params.h"

namespace orbeez {
namespace {

sdk::ParamSet sample_params() {
  sdk::ParamSet p;
  p.set("enabled", true);
  p.set("features", std::int64_t{1000});
  p.set("voxel_size", 0.02);
  p.set("loss", std::string("huber"));
  p.set("background", std::vector<double>{0.1, 0.2, 0.3});
  return p;
}

TEST(ParamSet, TypedGetters) {
  const sdk::ParamSet p = sample_params();
  EXPECT_TRUE(p.get_bool("enabled"));
  EXPECT_EQ(p.get_int("features"), 1000);
  EXPECT_DOUBLE_EQ(p.get_real("voxel_size"), 0.02);
  EXPECT_EQ(p.get_string("loss"), "huber");
  EXPECT_EQ(p.get_real_list("background"), (std::vector<double>{0.1, 0.2, 0.3}));
  EXPECT_TRUE(p.has("loss"));
  EXPECT_FALSE(p.has("nope"));
  EXPECT_EQ(p.values().size(), 5u);
}

TEST(ParamSet, IntegerPromotesToReal) {
  // A user writing `voxel_size: 1` means 1.0.
  sdk::ParamSet p;
  p.set("scale", std::int64_t{3});
  EXPECT_DOUBLE_EQ(p.get_real("scale"), 3.0);
  EXPECT_EQ(p.get_int("scale"), 3);
}

TEST(ParamSet, WrongTypeOrUnknownNameThrows) {
  const sdk::ParamSet p = sample_params();
  EXPECT_THROW(p.get_int("voxel_size"), std::bad_variant_access);  // no real -> int narrowing
  EXPECT_THROW(p.get_bool("features"), std::bad_variant_access);
  EXPECT_THROW(p.get_string("enabled"), std::bad_variant_access);
  EXPECT_THROW(p.get_real("loss"), std::bad_variant_access);
  EXPECT_THROW(p.get_real_list("voxel_size"), std::bad_variant_access);
  try {
    p.get_real("voxel_sise");
    FAIL() << "expected out_of_range";
  } catch (const std::out_of_range& e) {
    EXPECT_NE(std::string(e.what()).find("voxel_sise"), std::string::npos) << e.what();
  }
}

TEST(ParamSet, SetReplaces) {
  sdk::ParamSet p = sample_params();
  p.set("features", std::int64_t{5});
  EXPECT_EQ(p.get_int("features"), 5);
  EXPECT_STREQ(sdk::to_string(sdk::ParamType::real_list), "real list");
}

TEST(ImageView, StrideSkipsRowPadding) {
  // A 3 x 2 RGB image inside rows of 11 elements (9 used, 2 padding).
  std::vector<std::uint8_t> buffer(2 * 11, 255);
  for (int y = 0; y < 2; ++y)
    for (int x = 0; x < 3; ++x)
      for (int c = 0; c < 3; ++c)
        buffer[y * 11 + x * 3 + c] = static_cast<std::uint8_t>(100 * y + 10 * x + c);
  const sdk::ColorView view{buffer.data(), 3, 2, 3, 11};
  EXPECT_FALSE(view.empty());
  EXPECT_EQ(view.row_stride(), 11u);
  EXPECT_EQ(view.at(2, 1, 1), 121);
  EXPECT_EQ(view.at(0, 1, 0), 100);
  EXPECT_EQ(view.row(1), buffer.data() + 11);

  const sdk::ColorView tight{buffer.data(), 3, 2, 3, 0};
  EXPECT_EQ(tight.row_stride(), 9u);
  EXPECT_TRUE(sdk::ColorView{}.empty());
}

TEST(Image, FromViewIsATightDeepCopy) {
  std::vector<float> buffer(3 * 4, -1.0f);  // 2 x 3 depth image in rows of 4
  for (int y = 0; y < 3; ++y)
    for (int x = 0; x < 2; ++x) buffer[y * 4 + x] = static_cast<float>(y * 10 + x);
  const sdk::DepthView view{buffer.data(), 2, 3, 1, 4};
  const sdk::DepthImage image = sdk::DepthImage::from_view(view);
  buffer.assign(buffer.size(), 0.0f);  // the copy must not alias the source
  ASSERT_EQ(image.width(), 2);
  ASSERT_EQ(image.height(), 3);
  ASSERT_EQ(image.channels(), 1);
  ASSERT_EQ(image.size(), 6u);  // padding dropped
  for (int y = 0; y < 3; ++y)
    for (int x = 0; x < 2; ++x) EXPECT_EQ(image.at(x, y), static_cast<float>(y * 10 + x));
  const sdk::DepthView back = image.view();
  EXPECT_EQ(back.stride, 0u);
  EXPECT_EQ(back.data, image.data());
  EXPECT_EQ(back.at(1, 2), 21.0f);
}

TEST(Image, ConstructsFilledAndCopiesEmptyViewsAsEmpty) {
  sdk::ColorImage image(4, 2, 3, 7);
  EXPECT_EQ(image.size(), 24u);
  EXPECT_EQ(image.at(3, 1, 2), 7);
  image.at(3, 1, 2) = 9;
  EXPECT_EQ(image.data()[23], 9);
  EXPECT_TRUE(sdk::ColorImage().empty());
  // A view without pixels (e.g. the depth of a monocular frame) copies to an empty image.
  const sdk::DepthView no_pixels{nullptr, 640, 480, 1, 0};
  EXPECT_TRUE(sdk::DepthImage::from_view(no_pixels).empty());
}

}  // namespace
}  // namespace orbeez
