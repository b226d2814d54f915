// Compiles image.h first in its own translation unit: the header must include what it uses.
#include "orbeez/sdk/image.h"
#include "orbeez/sdk/image.h"  // and tolerate a second inclusion

#include <gtest/gtest.h>

TEST(HeaderSelfContained, Image) { SUCCEED(); }
