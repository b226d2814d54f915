// Compiles orbeez_sdk.h first in its own translation unit: the header must include what it uses.
#include "orbeez/sdk/orbeez_sdk.h"
#include "orbeez/sdk/orbeez_sdk.h"  // and tolerate a second inclusion

#include <gtest/gtest.h>

TEST(HeaderSelfContained, OrbeezSdk) { SUCCEED(); }
