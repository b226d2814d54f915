// Compiles export.h first in its own translation unit: the header must include what it uses.
#include "orbeez/sdk/export.h"
#include "orbeez/sdk/export.h"  // and tolerate a second inclusion

#include <gtest/gtest.h>

TEST(HeaderSelfContained, Export) { SUCCEED(); }
