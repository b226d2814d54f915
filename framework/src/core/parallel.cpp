#include "orbeez/framework/parallel.h"

#include <exception>
#include <system_error>
#include <thread>
#include <vector>

namespace orbeez {

namespace {
// Set while a thread runs a share: a run_in_parallel inside a share (the geometry reference's
// frame loaders each rendering a synthetic frame on its rows) runs its shares on that thread,
// so nested loops never start more threads than the outer budget.
thread_local bool in_share = false;
}  // namespace

void run_in_parallel(std::size_t threads, const std::function<void(std::size_t)>& work) {
  const std::size_t n = threads == 0 ? 1 : threads;
  std::vector<std::exception_ptr> errors(n);
  const auto share = [&](std::size_t t) {
    const bool outer = in_share;
    in_share = true;
    try {
      work(t);
    } catch (...) {
      errors[t] = std::current_exception();
    }
    in_share = outer;
  };
  std::vector<std::thread> pool;
  std::vector<std::size_t> inline_shares;
  pool.reserve(n - 1);
  for (std::size_t t = 1; t < n && !in_share; ++t) {
    try {
      pool.emplace_back(share, t);
    } catch (const std::system_error&) {
      inline_shares.push_back(t);  // no thread to be had: this one does it
    }
  }
  if (in_share) {  // nested: every share here, in order
    for (std::size_t t = 1; t < n; ++t) inline_shares.push_back(t);
  }
  share(0);
  for (const std::size_t t : inline_shares) share(t);
  for (std::thread& th : pool) th.join();
  for (const std::exception_ptr& e : errors)
    if (e) std::rethrow_exception(e);
}

}  // namespace orbeez
