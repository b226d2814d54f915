#include "orbeez/framework/parallel.h"

#include <exception>
#include <system_error>
#include <thread>
#include <vector>

namespace orbeez {

void run_in_parallel(std::size_t threads, const std::function<void(std::size_t)>& work) {
  const std::size_t n = threads == 0 ? 1 : threads;
  std::vector<std::exception_ptr> errors(n);
  const auto share = [&](std::size_t t) {
    try {
      work(t);
    } catch (...) {
      errors[t] = std::current_exception();
    }
  };
  std::vector<std::thread> pool;
  std::vector<std::size_t> inline_shares;
  pool.reserve(n - 1);
  for (std::size_t t = 1; t < n; ++t) {
    try {
      pool.emplace_back(share, t);
    } catch (const std::system_error&) {
      inline_shares.push_back(t);  // no thread to be had: this one does it
    }
  }
  share(0);
  for (const std::size_t t : inline_shares) share(t);
  for (std::thread& th : pool) th.join();
  for (const std::exception_ptr& e : errors)
    if (e) std::rethrow_exception(e);
}

}  // namespace orbeez
