// A fixed share of work on each of a few threads, for the host's own loops (the evaluation's
// nearest neighbours and reference surface, the synthetic renderer). Plugins have their own pools.
#pragma once

#include <cstddef>
#include <functional>

namespace orbeez {

// Runs work(t) for every t in [0, threads), share 0 on the calling thread, and returns once all
// have finished. threads 0 is taken as 1. The first exception a share throws (in share order) is
// rethrown after every share has finished; a thread that cannot be started runs its share on the
// calling thread instead. Callers that want results independent of the thread count write each
// share's results to their own slots and combine them in a fixed order. Called from inside a
// share, it starts no threads: every share runs on the calling thread, in order.
void run_in_parallel(std::size_t threads, const std::function<void(std::size_t)>& work);

}  // namespace orbeez
