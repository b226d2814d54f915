// Compiles compute_backend.h first in its own translation unit: the header must include what it uses.
#include "orbeez/sdk/compute_backend.h"
#include "orbeez/sdk/compute_backend.h"  // and tolerate a second inclusion

#include <gtest/gtest.h>

TEST(HeaderSelfContained, ComputeBackend) { SUCCEED(); }
