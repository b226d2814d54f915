// Orbeez SDK version and the versioned namespace.
//
// Every SDK symbol lives in orbeez::sdk::v1 (an inline namespace), so code compiled against
// stale headers of another major version fails to link instead of misbehaving at run time.
// Rules: interfaces are append-only within a major version; adding a method at the end of an
// interface or a field at the end of a value type bumps the minor version; removing or
// reordering anything bumps the major version and the namespace.
#pragma once

#define ORBEEZ_SDK_VERSION_MAJOR 1
#define ORBEEZ_SDK_VERSION_MINOR 0

#define ORBEEZ_SDK_NAMESPACE_BEGIN \
  namespace orbeez {                \
  namespace sdk {                   \
  inline namespace v1 {
#define ORBEEZ_SDK_NAMESPACE_END \
  }                              \
  }                              \
  }
