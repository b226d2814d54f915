// Compiles geometry.h first in its own translation unit: the header must include what it uses.
#include "orbeez/sdk/geometry.h"
#include "orbeez/sdk/geometry.h"  // and tolerate a second inclusion

#include <gtest/gtest.h>

TEST(HeaderSelfContained, Geometry) { SUCCEED(); }
