// Status and the guard that keeps exceptions inside a component.
#include <gtest/gtest.h>

#include <new>
#include <stdexcept>
#include <string>

#include "orbeez/sdk/status.h"

namespace orbeez {
namespace {

using sdk::Status;
using sdk::StatusCode;

bool contains(const std::string& text, const std::string& part) {
  return text.find(part) != std::string::npos;
}

TEST(Status, DefaultIsOkAndFactoriesSetTheCode) {
  EXPECT_TRUE(Status().is_ok());
  EXPECT_TRUE(Status::ok().is_ok());
  EXPECT_EQ(Status().to_string(), "ok");
  const Status s = Status::invalid_argument("parameter 'x' must be > 0");
  EXPECT_FALSE(s.is_ok());
  EXPECT_EQ(s.code(), StatusCode::invalid_argument);
  EXPECT_EQ(s.message(), "parameter 'x' must be > 0");
  EXPECT_EQ(s.to_string(), "invalid_argument: parameter 'x' must be > 0");
  EXPECT_EQ(Status::not_found("").code(), StatusCode::not_found);
  EXPECT_EQ(Status::failed_precondition("").code(), StatusCode::failed_precondition);
  EXPECT_EQ(Status::unavailable("").code(), StatusCode::unavailable);
  EXPECT_EQ(Status::io_error("").code(), StatusCode::io_error);
  EXPECT_EQ(Status::out_of_memory("").code(), StatusCode::out_of_memory);
  EXPECT_EQ(Status::internal("").code(), StatusCode::internal);
  EXPECT_EQ(Status::unimplemented("").code(), StatusCode::unimplemented);
  EXPECT_EQ(Status::cancelled("").code(), StatusCode::cancelled);
  EXPECT_STREQ(sdk::to_string(StatusCode::io_error), "io_error");
  EXPECT_STREQ(sdk::to_string(static_cast<StatusCode>(99)), "unknown");
}

TEST(Guard, StdExceptionBecomesInternalWithItsMessage) {
  const Status s = sdk::guard("step", []() -> Status { throw std::runtime_error("ray buffer overflow"); });
  EXPECT_EQ(s.code(), StatusCode::internal);
  EXPECT_TRUE(contains(s.message(), "step")) << s.message();
  EXPECT_TRUE(contains(s.message(), "ray buffer overflow")) << s.message();
}

TEST(Guard, BadAllocBecomesOutOfMemory) {
  const Status s = sdk::guard("alloc", []() -> Status { throw std::bad_alloc(); });
  EXPECT_EQ(s.code(), StatusCode::out_of_memory);
  EXPECT_TRUE(contains(s.message(), "alloc"));
  // Subclasses too (new[] with a negative size throws bad_array_new_length).
  EXPECT_EQ(sdk::guard("x", []() -> Status { throw std::bad_array_new_length(); }).code(),
            StatusCode::out_of_memory);
}

TEST(Guard, NonStandardThrowBecomesUnknownException) {
  const Status s = sdk::guard("track", []() -> Status { throw 42; });
  EXPECT_EQ(s.code(), StatusCode::internal);
  EXPECT_TRUE(contains(s.message(), "unknown exception")) << s.message();
  EXPECT_TRUE(contains(s.message(), "track"));
}

TEST(Guard, PassesStatusesThrough) {
  EXPECT_TRUE(sdk::guard("ok", [] { return Status::ok(); }).is_ok());
  const Status s = sdk::guard("load", [] { return Status::io_error("cannot read /x"); });
  EXPECT_EQ(s.code(), StatusCode::io_error);
  EXPECT_EQ(s.message(), "cannot read /x");  // untouched, no prefix added
}

int g_reached = 0;

Status two_steps(Status first) {
  ORBEEZ_RETURN_IF_ERROR(first);
  ++g_reached;
  return Status::ok();
}

Status guarded_block(bool fail) {
  ORBEEZ_GUARD("configure", {
    if (fail) throw std::invalid_argument("bad value");
    return Status::ok();
  });
}

TEST(Guard, ReturnIfErrorStopsOnlyOnFailure) {
  g_reached = 0;
  EXPECT_TRUE(two_steps(Status::ok()).is_ok());
  EXPECT_EQ(g_reached, 1);
  const Status s = two_steps(Status::not_found("keyframe 7"));
  EXPECT_EQ(s.code(), StatusCode::not_found);
  EXPECT_EQ(s.message(), "keyframe 7");
  EXPECT_EQ(g_reached, 1);
}

TEST(Guard, GuardMacroWrapsABlock) {
  EXPECT_TRUE(guarded_block(false).is_ok());
  const Status s = guarded_block(true);
  EXPECT_EQ(s.code(), StatusCode::internal);
  EXPECT_TRUE(contains(s.message(), "configure"));
  EXPECT_TRUE(contains(s.message(), "bad value"));
}

}  // namespace
}  // namespace orbeez
