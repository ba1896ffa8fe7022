// A parallel for over XLA's intra-op thread pool, shared by the CPU kernels
// (rasterize_cpu.cc, blur_cpu.cc).
#pragma once

#include <algorithm>
#include <atomic>
#include <condition_variable>
#include <cstdint>
#include <cstdlib>
#include <functional>
#include <limits>
#include <memory>
#include <mutex>
#include <thread>
#include <vector>

#include "xla/ffi/api/ffi.h"

namespace udgs {

namespace ffi = xla::ffi;

// UDGS_NUM_THREADS caps the number of threads a call uses (read on every call, so tests
// can vary it); 0 or unset means all that are available.
inline int ThreadCap() {
  if (const char* env = std::getenv("UDGS_NUM_THREADS")) {
    int n = std::atoi(env);
    if (n > 0) return n;
  }
  return std::numeric_limits<int>::max();
}

// Runs fn(worker, item) for item in [0, n), items handed out dynamically (tiles differ a
// lot in cost), worker in [0, threads()) naming per-thread scratch. On XLA's intra-op pool
// when the handler has one, else on threads started for the call (standalone use).
//
// The calling thread takes items too, and waits only for the items to be done, never for
// a pool task to start: if the pool is busy (XLA runs other work on it, or this handler is
// itself on a pool thread) the caller does all the work, and a task that starts late finds
// no item left and returns without touching the caller's (by then gone) state, which is
// why that state lives in a shared_ptr.
class Pool {
 public:
  Pool() = default;
  explicit Pool(ffi::ThreadPool* xla) : xla_(xla) {}

  int threads() const {
    int64_t t = xla_ ? xla_->num_threads() : static_cast<int64_t>(std::thread::hardware_concurrency());
    t = std::min<int64_t>(std::max<int64_t>(t, 1), ThreadCap());
    return static_cast<int>(t);
  }

  template <typename Fn>
  void For(int64_t n, Fn&& fn) const {
    const int workers = static_cast<int>(std::min<int64_t>(threads(), n));
    if (workers <= 1) {
      for (int64_t i = 0; i < n; ++i) fn(0, i);
      return;
    }
    struct State {
      std::atomic<int64_t> next{0}, done{0};
      std::atomic<int> worker{1};
      int64_t n = 0;
      std::function<void(int, int64_t)> fn;
      std::mutex mu;
      std::condition_variable cv;
    };
    auto st = std::make_shared<State>();
    st->n = n;
    st->fn = [&fn](int w, int64_t i) { fn(w, i); };
    auto body = [](State& s, int w) {
      int64_t mine = 0;
      for (int64_t i; (i = s.next.fetch_add(1)) < s.n; ++mine) s.fn(w, i);
      if (mine > 0 && s.done.fetch_add(mine) + mine == s.n) {
        { std::lock_guard<std::mutex> lock(s.mu); }
        s.cv.notify_all();
      }
    };
    std::vector<std::thread> spawned;
    for (int w = 1; w < workers; ++w) {
      if (xla_) {
        xla_->Schedule([st, body] { body(*st, st->worker.fetch_add(1)); });
      } else {
        spawned.emplace_back([st, body] { body(*st, st->worker.fetch_add(1)); });
      }
    }
    body(*st, 0);
    {
      std::unique_lock<std::mutex> lock(st->mu);
      st->cv.wait(lock, [&] { return st->done.load() == n; });
    }
    for (auto& t : spawned) t.join();
  }

 private:
  ffi::ThreadPool* xla_ = nullptr;
};

}  // namespace udgs
