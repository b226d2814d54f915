// Compiles params.h first in its own translation unit: the header must include what it uses.
#include "orbeez/sdk/params.h"
#include "orbeez/sdk/params.h"  // and tolerate a second inclusion

#include <gtest/gtest.h>

TEST(HeaderSelfContained, Params) { SUCCEED(); }
