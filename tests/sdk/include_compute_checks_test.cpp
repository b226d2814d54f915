// Compiles compute_checks.h first in its own translation unit: the header must include what it uses.
#include "orbeez/sdk/compute_checks.h"
#include "orbeez/sdk/compute_checks.h"  // and tolerate a second inclusion

#include <gtest/gtest.h>

TEST(HeaderSelfContained, ComputeChecks) { SUCCEED(); }
