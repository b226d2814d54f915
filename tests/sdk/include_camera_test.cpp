// Compiles camera.h first in its own translation unit: the header must include what it uses.
#include "orbeez/sdk/camera.h"
#include "orbeez/sdk/camera.h"  // and tolerate a second inclusion

#include <gtest/gtest.h>

TEST(HeaderSelfContained, Camera) { SUCCEED(); }
