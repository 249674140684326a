// Shared by the project's CPU kernels (gsrealblur.kernels puts this folder on their include path).
#pragma once

#include <ATen/Parallel.h>

#include <algorithm>
#include <atomic>
#include <cstdint>
#include <thread>
#include <vector>

namespace gsrealblur {

// Run body(begin, end) over [0, n) on at::get_num_threads() threads (std::thread: OpenMP pragmas would need the
// kernel built against torch's own OpenMP runtime), one item at a time. Each item is independent, so the result
// does not depend on the number of threads.
template <typename F>
void parallel_items(int64_t n, const F& body) {
  const int64_t threads = std::max<int64_t>(1, std::min<int64_t>(at::get_num_threads(), n));
  if (threads == 1) {
    body(0, n);
    return;
  }
  std::atomic<int64_t> next{0};
  auto worker = [&]() {
    for (int64_t i = next.fetch_add(1); i < n; i = next.fetch_add(1)) body(i, i + 1);
  };
  std::vector<std::thread> pool;
  for (int64_t t = 1; t < threads; ++t) pool.emplace_back(worker);
  worker();
  for (auto& th : pool) th.join();
}

}  // namespace gsrealblur
