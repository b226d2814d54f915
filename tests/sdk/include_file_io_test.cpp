// Compiles file_io.h first in its own translation unit: the header must include what it uses.
#include "orbeez/sdk/file_io.h"
#include "orbeez/sdk/file_io.h"  // and tolerate a second inclusion

#include <gtest/gtest.h>

TEST(HeaderSelfContained, FileIo) { SUCCEED(); }
