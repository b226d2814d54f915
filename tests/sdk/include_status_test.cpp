// Compiles status.h first in its own translation unit: the header must include what it uses.
#include "orbeez/sdk/status.h"
#include "orbeez/sdk/status.h"  // and tolerate a second inclusion

#include <gtest/gtest.h>

TEST(HeaderSelfContained, Status) { SUCCEED(); }
