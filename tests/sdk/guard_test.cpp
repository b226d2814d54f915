// The exception guards ORBEEZ_PLUGIN wraps around a plugin class (export.h): every entry point,
// Frontend::stats (SDK 1.3) included, turns an exception into a Status naming the call.
#include <gtest/gtest.h>

#include <new>
#include <stdexcept>
#include <string>

#include "orbeez/sdk/export.h"

namespace orbeez {
namespace {

using namespace sdk;

// A front end whose entry points throw what `kind` says: 0 runtime_error, 1 bad_alloc, 2 an int.
class ThrowingFrontend : public Frontend {
 public:
  int kind = 0;
  Status configure(const ParamSet&, HostContext&) override { return Status::ok(); }
  Status track(const Frame&, const TrackContext&, TrackingResult&) override { raise("track"); }
  Status stats(FrontendStats&) const override { raise("stats"); }

 private:
  [[noreturn]] void raise(const char* where) const {
    if (kind == 1) throw std::bad_alloc();
    if (kind == 2) throw 42;
    throw std::runtime_error(std::string("threw in ") + where);
  }
};

TEST(SdkGuards, FrontendStatsExceptionsComeBackAsStatuses) {
  detail::GuardedFrontend<ThrowingFrontend> frontend;
  const Frontend& as_interface = frontend;
  FrontendStats stats;
  frontend.kind = 0;
  Status s = as_interface.stats(stats);
  EXPECT_EQ(s.code(), StatusCode::internal);
  EXPECT_NE(s.message().find("stats"), std::string::npos) << s.message();
  EXPECT_NE(s.message().find("threw in stats"), std::string::npos) << s.message();
  frontend.kind = 1;
  EXPECT_EQ(as_interface.stats(stats).code(), StatusCode::out_of_memory);
  frontend.kind = 2;
  s = as_interface.stats(stats);
  EXPECT_EQ(s.code(), StatusCode::internal);
  EXPECT_NE(s.message().find("stats"), std::string::npos) << s.message();
  // The other entry points as before.
  frontend.kind = 0;
  TrackingResult result;
  EXPECT_EQ(frontend.track(Frame{}, TrackContext{}, result).code(), StatusCode::internal);
}

}  // namespace
}  // namespace orbeez
