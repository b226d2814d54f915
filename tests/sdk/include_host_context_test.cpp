// Compiles host_context.h first in its own translation unit: the header must include what it uses.
#include "orbeez/sdk/host_context.h"
#include "orbeez/sdk/host_context.h"  // and tolerate a second inclusion

#include <gtest/gtest.h>

TEST(HeaderSelfContained, HostContext) { SUCCEED(); }
