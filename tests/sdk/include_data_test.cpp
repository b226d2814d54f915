// Compiles data.h first in its own translation unit: the header must include what it uses.
#include "orbeez/sdk/data.h"
#include "orbeez/sdk/data.h"  // and tolerate a second inclusion

#include <gtest/gtest.h>

TEST(HeaderSelfContained, Data) { SUCCEED(); }
