#include <gtest/gtest.h>

#include "config_test_support.h"
#include "orbeez/framework/config.h"

namespace orbeez {
namespace {

using sdk::ParamSpec;
using sdk::ParamType;

const ParamSpec kPointsMapParams[] = {
    {"voxel_size", ParamType::real, "0.02", "voxel edge in metres", 0.001, 1.0},
    {"max_points", ParamType::integer, "100000", "point budget", 1, 10000000},
    {"colored", ParamType::boolean, "true", "keep colours"},
    {"loss", ParamType::string, "l2", "photometric loss", 1.0, 0.0, "l2|huber|l1"},
    {"label", ParamType::string, "", "free text"},
    {"bounds", ParamType::real_list, "[-1, -1, -1, 1, 1, 1]", "scene box", -100, 100},
    {"offset", ParamType::integer, "-3", "any integer"},
};
constexpr std::size_t kCount = sizeof(kPointsMapParams) / sizeof(kPointsMapParams[0]);

RawParams raw(std::initializer_list<std::pair<std::string, RawParam>> entries) { return RawParams(entries); }

std::string params_error(const RawParams& params, const ParamSpec* specs = kPointsMapParams,
                         std::size_t count = kCount) {
  try {
    validate_params("points_map", specs, count, params, "maps[0]");
  } catch (const ConfigError& e) {
    return e.what();
  }
  ADD_FAILURE() << "expected a ConfigError";
  return "<no error>";
}

TEST(ValidateParams, FillsEveryDefault) {
  const sdk::ParamSet set = validate_params("points_map", kPointsMapParams, kCount, {}, "maps[0]");
  EXPECT_EQ(set.values().size(), kCount);
  EXPECT_DOUBLE_EQ(set.get_real("voxel_size"), 0.02);
  EXPECT_EQ(set.get_int("max_points"), 100000);
  EXPECT_TRUE(set.get_bool("colored"));
  EXPECT_EQ(set.get_string("loss"), "l2");
  EXPECT_EQ(set.get_string("label"), "");
  EXPECT_EQ(set.get_real_list("bounds"), (std::vector<double>{-1, -1, -1, 1, 1, 1}));
  EXPECT_EQ(set.get_int("offset"), -3);
}

TEST(ValidateParams, ConvertsGivenValues) {
  const sdk::ParamSet set = validate_params("points_map", kPointsMapParams, kCount,
                                            raw({{"voxel_size", RawParam::scalar("0.05")},
                                                 {"max_points", RawParam::scalar("+42")},
                                                 {"colored", RawParam::scalar("false")},
                                                 {"loss", RawParam::scalar("huber")},
                                                 {"label", RawParam::scalar("hello world")},
                                                 {"bounds", RawParam::list({"0", "1.5", "-2e1"})}}),
                                            "maps[0]");
  EXPECT_DOUBLE_EQ(set.get_real("voxel_size"), 0.05);
  EXPECT_EQ(set.get_int("max_points"), 42);
  EXPECT_FALSE(set.get_bool("colored"));
  EXPECT_EQ(set.get_string("loss"), "huber");
  EXPECT_EQ(set.get_string("label"), "hello world");
  EXPECT_EQ(set.get_real_list("bounds"), (std::vector<double>{0, 1.5, -20}));
}

TEST(ValidateParams, IntegerIsAcceptedForARealParameter) {
  const sdk::ParamSet set = validate_params("points_map", kPointsMapParams, kCount,
                                            raw({{"voxel_size", RawParam::scalar("1")}}), "m");
  EXPECT_DOUBLE_EQ(set.get_real("voxel_size"), 1.0);
}

TEST(ValidateParams, UnknownNameSuggestsTheNearestAndTheListCommand) {
  EXPECT_EQ(params_error(raw({{"voxle_size", RawParam::scalar("0.1")}})),
            "maps[0] (points_map): unknown parameter 'voxle_size' (did you mean 'voxel_size'?); run `orbeez "
            "plugins "
            "--params points_map` to list them");
  RawParam at_line = RawParam::scalar("1", 12);
  EXPECT_EQ(
      params_error(raw({{"zzzzzzzz", at_line}})),
      "maps[0] (points_map), line 12: unknown parameter 'zzzzzzzz'; run `orbeez plugins --params points_map` "
      "to list them");
  const std::string e = params_error(raw({{"anything", RawParam::scalar("1")}}), nullptr, 0);
  EXPECT_NE(e.find("this plugin takes no parameters"), std::string::npos) << e;
}

TEST(ValidateParams, WrongTypeNamesTheValue) {
  std::string e = params_error(raw({{"max_points", RawParam::scalar("many")}}));
  EXPECT_NE(e.find("parameter 'max_points' must be an integer in [1, 10000000] (got 'many')"),
            std::string::npos)
      << e;
  e = params_error(raw({{"max_points", RawParam::scalar("2.5")}}));
  EXPECT_NE(e.find("must be an integer"), std::string::npos) << e;
  e = params_error(raw({{"colored", RawParam::scalar("1")}}));
  EXPECT_NE(e.find("parameter 'colored' must be true or false (got '1')"), std::string::npos) << e;
  e = params_error(raw({{"voxel_size", RawParam::list({"1"})}}));
  EXPECT_NE(e.find("parameter 'voxel_size' must be a number in [0.001, 1] (got '[1]')"), std::string::npos)
      << e;
  e = params_error(raw({{"label", RawParam::list({"a", "b"})}}));
  EXPECT_NE(e.find("parameter 'label' must be a single value, not a list"), std::string::npos) << e;
  e = params_error(raw({{"offset", RawParam::scalar("99999999999999999999")}}));
  EXPECT_NE(e.find("parameter 'offset' must be an integer (got"), std::string::npos) << e;
}

TEST(ValidateParams, OutOfRangeNamesTheRange) {
  std::string e = params_error(raw({{"voxel_size", RawParam::scalar("5", 7)}}));
  EXPECT_EQ(e,
            "maps[0] (points_map), line 7: parameter 'voxel_size' must be a number in [0.001, 1] (got '5')");
  e = params_error(raw({{"max_points", RawParam::scalar("0")}}));
  EXPECT_NE(e.find("in [1, 10000000] (got '0')"), std::string::npos) << e;
  // No range declared: any int64 is fine.
  const sdk::ParamSet set = validate_params("points_map", kPointsMapParams, kCount,
                                            raw({{"offset", RawParam::scalar("-123456789012")}}), "m");
  EXPECT_EQ(set.get_int("offset"), -123456789012);
}

TEST(ValidateParams, NotAmongTheChoices) {
  const std::string e = params_error(raw({{"loss", RawParam::scalar("hubr")}}));
  EXPECT_NE(e.find("parameter 'loss' must be one of l2, huber, l1 (got 'hubr'; did you mean 'huber'?)"),
            std::string::npos)
      << e;
}

TEST(ValidateParams, ListsAreCheckedItemByItem) {
  std::string e = params_error(raw({{"bounds", RawParam::scalar("1")}}));
  EXPECT_NE(
      e.find("parameter 'bounds' must be a list of numbers, each in [-100, 100], e.g. [0.1, 0.2] (got '1')"),
      std::string::npos)
      << e;
  e = params_error(raw({{"bounds", RawParam::list({"0", "x"})}}));
  EXPECT_NE(e.find("(entry 1 is 'x')"), std::string::npos) << e;
  e = params_error(raw({{"bounds", RawParam::list({"0", "500"})}}));
  EXPECT_NE(e.find("(entry 1 is '500')"), std::string::npos) << e;
  const sdk::ParamSet set =
      validate_params("points_map", kPointsMapParams, kCount, raw({{"bounds", RawParam::list({})}}), "m");
  EXPECT_TRUE(set.get_real_list("bounds").empty());
}

TEST(ValidateParams, OverrideOriginIsNamed) {
  RawParam from_set = RawParam::scalar("abc");
  from_set.override_text = "maps.0.params.voxel_size=abc";
  const std::string e = params_error(raw({{"voxel_size", from_set}}));
  EXPECT_EQ(e.rfind("maps[0] (points_map), --set maps.0.params.voxel_size=abc: parameter 'voxel_size'", 0),
            0u)
      << e;
}

TEST(ValidateParams, WorksOnParsedConfigs) {
  const RunConfig c = parse_config(std::string(test::kMinimalConfig) +
                                       "maps:\n"
                                       "  - plugin: points_map\n"
                                       "    params:\n"
                                       "      voxel_size: 0.5\n"
                                       "      voxle_size: 0.1\n",
                                   "demo.yaml");
  try {
    validate_params("points_map", kPointsMapParams, kCount, c.maps[0].params, param_where(c, "maps[0]"));
    FAIL() << "expected ConfigError";
  } catch (const ConfigError& e) {
    EXPECT_EQ(
        std::string(e.what()),
        "config 'demo.yaml' maps[0] (points_map), line 12: unknown parameter 'voxle_size' (did you mean "
        "'voxel_size'?); run `orbeez plugins --params points_map` to list them");
  }
}

TEST(ValidateParams, BadDefaultIsAPluginBug) {
  const ParamSpec broken[] = {{"steps", ParamType::integer, "lots", "iterations", 1, 100}};
  std::string e = params_error({}, broken, 1);
  EXPECT_NE(e.find("plugin 'points_map' declares its parameters wrongly"), std::string::npos) << e;
  EXPECT_NE(e.find("'lots'"), std::string::npos) << e;
  EXPECT_NE(e.find("bug in the plugin"), std::string::npos) << e;
  const ParamSpec out_of_range[] = {{"steps", ParamType::integer, "0", "iterations", 1, 100}};
  e = params_error({}, out_of_range, 1);
  EXPECT_NE(e.find("bug in the plugin"), std::string::npos) << e;
  const ParamSpec bad_yaml[] = {{"bounds", ParamType::real_list, "[1, 2", "box"}};
  e = params_error({}, bad_yaml, 1);
  EXPECT_NE(e.find("is not a YAML value"), std::string::npos) << e;
  const ParamSpec twice[] = {{"a", ParamType::integer, "1", ""}, {"a", ParamType::integer, "1", ""}};
  e = params_error({}, twice, 2);
  EXPECT_NE(e.find("declared twice"), std::string::npos) << e;
  // A given value does not excuse a broken default of another parameter.
  e = params_error(raw({{"voxel_size", RawParam::scalar("0.1")}}), broken, 1);
  EXPECT_NE(e.find("unknown parameter 'voxel_size'"), std::string::npos) << e;
}

TEST(FormatParamValue, WritesWhatAUserWouldType) {
  EXPECT_EQ(format_param_value(true), "true");
  EXPECT_EQ(format_param_value(false), "false");
  EXPECT_EQ(format_param_value(std::int64_t{-16}), "-16");
  EXPECT_EQ(format_param_value(0.02), "0.02");
  EXPECT_EQ(format_param_value(std::string("huber")), "huber");
  EXPECT_EQ(format_param_value(std::vector<double>{0, 0.5, -1}), "[0, 0.5, -1]");
  EXPECT_EQ(format_param_value(std::vector<double>{}), "[]");
}

TEST(FormatParamValue, RoundTripsThroughValidation) {
  const ParamSpec spec[] = {{"x", ParamType::real, "0.1", ""}};
  const sdk::ParamSet set = validate_params("p", spec, 1, {}, "frontend");
  const std::string text = format_param_value(set.values().at("x"));
  const sdk::ParamSet again = validate_params("p", spec, 1, raw({{"x", RawParam::scalar(text)}}), "frontend");
  EXPECT_EQ(again.get_real("x"), 0.1);
}

}  // namespace
}  // namespace orbeez
