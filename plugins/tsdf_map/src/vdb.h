// OpenVDB and TBB headers for this plugin. Plugins build with -fvisibility=hidden, but OpenVDB's
// headers carry no visibility attributes: compiled hidden, references to the library's template
// statics resolve to private copies and openvdb::initialize() crashes (checked with a 3-line
// program). So its declarations keep default visibility; our own code stays hidden.
#pragma once

#pragma GCC visibility push(default)
#include <openvdb/io/File.h>
#include <openvdb/openvdb.h>
#include <openvdb/tools/VolumeToMesh.h>
#include <tbb/blocked_range.h>
#include <tbb/enumerable_thread_specific.h>
#include <tbb/parallel_for.h>
#include <tbb/task_arena.h>
#pragma GCC visibility pop
