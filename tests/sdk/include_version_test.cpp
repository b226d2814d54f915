// Compiles version.h first in its own translation unit: the header must include what it uses.
#include "orbeez/sdk/version.h"
#include "orbeez/sdk/version.h"  // and tolerate a second inclusion

#include <gtest/gtest.h>

TEST(HeaderSelfContained, Version) { SUCCEED(); }
