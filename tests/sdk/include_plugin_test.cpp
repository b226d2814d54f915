// Compiles plugin.h first in its own translation unit: the header must include what it uses.
#include "orbeez/sdk/plugin.h"
#include "orbeez/sdk/plugin.h"  // and tolerate a second inclusion

#include <gtest/gtest.h>

TEST(HeaderSelfContained, Plugin) { SUCCEED(); }
