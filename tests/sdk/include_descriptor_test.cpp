// Compiles descriptor.h first in its own translation unit: the header must include what it uses.
#include "orbeez/sdk/descriptor.h"
#include "orbeez/sdk/descriptor.h"  // and tolerate a second inclusion

#include <gtest/gtest.h>

TEST(HeaderSelfContained, Descriptor) { SUCCEED(); }
