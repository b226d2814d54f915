// Orbeez SDK version and the versioned namespace.
//
// Every SDK symbol lives in orbeez::sdk::v1 (an inline namespace), so code compiled against
// stale headers of another major version fails to link instead of misbehaving at run time.
// Rules within a major version:
//  - Interfaces are append-only: a method added at the end bumps the minor version, and the host
//    calls it only on plugins whose descriptor says sdk_minor >= that minor.
//  - Value types are frozen: they travel inside std::vector, arrays and shared_ptr, where a new
//    field would change the element size under an older plugin. New data goes into new types
//    (reached through new methods). PluginDescriptor grows only at its end, with struct_size
//    telling the host which fields exist (at least kPluginDescriptorSizeV1_0).
//  - Removing or reordering anything bumps the major version and the namespace.
// History: 1.0 the first SDK; 1.1 appends ComputeBackend::render_rays (inference rendering with
// early termination) and field_backward_inputs / ray_gradients (input gradients for photometric
// pose refinement). The host hands maps their backend behind a proxy that answers those with
// `unimplemented` when the backend's descriptor says 1.0 (framework/versioned_compute.h). 1.2
// appends HostContext::deterministic() (sequential runs: bound work by counts, not by time); a
// host implements it, so a 1.2 plugin is refused by a 1.0/1.1 host (sdk_minor newer than the host's).
// 1.3 appends Frontend::stats() (what a front end holds: keyframes, points, memory); the host
// calls it only on front ends whose descriptor says 1.3 or newer. 1.4 appends
// Map::render_at_time (renders with the appearance of a moment: per-keyframe exposure); the host
// calls it only on maps whose descriptor says 1.4 or newer, render() on older ones. 1.5 appends
// ComputeBackend::occupancy_finalize, occupancy_mark_cells, color_affine_forward / color_affine_backward and
// scale_near_gradients (training-step work that nerf_map did on the host, so a GPU backend keeps
// the step on the device); the host's proxy answers them with `unimplemented` for older backends,
// and nerf_map then runs the host path. 1.6 appends ComputeBackend::render_rays_readout (render_rays
// with the opacity-crossing depth, a density-only mode and an opacity stop, so a median depth map
// needs no second pass); older backends get `unimplemented` from the proxy, and nerf_map keeps
// its density pass for them.
#pragma once

#define ORBEEZ_SDK_VERSION_MAJOR 1
#define ORBEEZ_SDK_VERSION_MINOR 6

#define ORBEEZ_SDK_NAMESPACE_BEGIN \
  namespace orbeez {                \
  namespace sdk {                   \
  inline namespace v1 {
#define ORBEEZ_SDK_NAMESPACE_END \
  }                              \
  }                              \
  }
