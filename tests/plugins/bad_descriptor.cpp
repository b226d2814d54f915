// A plugin library with a deliberately incompatible descriptor (which field is wrong is chosen
// at compile time), exported by hand under the SDK's aliases. The host must refuse it before
// calling create, with a message naming both sides.
#include <boost/dll/alias.hpp>

#include "orbeez/sdk/descriptor.h"

namespace fixture {
using namespace orbeez::sdk;

const PluginDescriptor* descriptor() {
  static const PluginDescriptor d{
      sizeof(PluginDescriptor),
#if defined(FIXTURE_BAD_SDK_MAJOR)
      ORBEEZ_SDK_VERSION_MAJOR + 1,
#else
      ORBEEZ_SDK_VERSION_MAJOR,
#endif
      0, PluginKind::map, FIXTURE_NAME, "0.0.1", "fixture with a wrong descriptor", ORBEEZ_SDK_COMPILER,
#if defined(FIXTURE_BAD_STDLIB)
      "libc++",
#else
      ORBEEZ_SDK_STDLIB,
#endif
#if defined(FIXTURE_BAD_ALIGNMENT)
      EIGEN_MAX_ALIGN_BYTES * 2,
#else
      EIGEN_MAX_ALIGN_BYTES,
#endif
      0, nullptr, 0};
  return &d;
}
// Must never be called: the host refuses the library first.
Plugin* create() { __builtin_trap(); }
void destroy(Plugin*) { __builtin_trap(); }
}  // namespace fixture

BOOST_DLL_ALIAS(fixture::descriptor, orbeez_plugin_descriptor_v1)
BOOST_DLL_ALIAS(fixture::create, orbeez_plugin_create_v1)
BOOST_DLL_ALIAS(fixture::destroy, orbeez_plugin_destroy_v1)
