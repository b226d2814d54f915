// Umbrella header: everything a plugin needs.
#pragma once

#include "orbeez/sdk/camera.h"
#include "orbeez/sdk/compute_backend.h"
#include "orbeez/sdk/compute_checks.h"
#include "orbeez/sdk/data.h"
#include "orbeez/sdk/descriptor.h"
#include "orbeez/sdk/export.h"
#include "orbeez/sdk/file_io.h"
#include "orbeez/sdk/frontend.h"
#include "orbeez/sdk/geometry.h"
#include "orbeez/sdk/host_context.h"
#include "orbeez/sdk/image.h"
#include "orbeez/sdk/map.h"
#include "orbeez/sdk/params.h"
#include "orbeez/sdk/plugin.h"
#include "orbeez/sdk/status.h"
#include "orbeez/sdk/version.h"
