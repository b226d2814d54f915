// Compiles map.h first in its own translation unit: the header must include what it uses.
#include "orbeez/sdk/map.h"
#include "orbeez/sdk/map.h"  // and tolerate a second inclusion

#include <gtest/gtest.h>

TEST(HeaderSelfContained, Map) { SUCCEED(); }
