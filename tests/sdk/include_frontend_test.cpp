// Compiles frontend.h first in its own translation unit: the header must include what it uses.
#include "orbeez/sdk/frontend.h"
#include "orbeez/sdk/frontend.h"  // and tolerate a second inclusion

#include <gtest/gtest.h>

TEST(HeaderSelfContained, Frontend) { SUCCEED(); }
