// Standalone driver of the CPU kernel for profiling (callgrind) and A/B timing, without
// Python or XLA in the process.
//
//   g++ -O3 -g -std=c++17 -fno-math-errno -fno-trapping-math -march=x86-64-v3
//       -I$(python -c 'import jax; print(jax.ffi.include_dir())') -Iffi
//       -DKERNEL_SRC='"rasterize_cpu.cc"' ffi/bench/harness.cc -o /tmp/harness -lpthread
//   (an older kernel, e.g. from `git show`: -I that folder and -DUDGS_OLD_KERNEL)
//   python ffi/bench/dump_scene.py /tmp/scene.bin            # bench_render's 640x480, 50k scene
//   UDGS_NUM_THREADS=1 valgrind --tool=callgrind /tmp/harness /tmp/scene.bin profile
//   /tmp/harness /tmp/scene.bin time 20                      # wall-clock medians
//   /tmp/harness /tmp/scene.bin phases 20                    # ... of sort, binning, splat set-up
//   /tmp/harness /tmp/scene.bin dump /tmp/out.bin             # all outputs, for ffi/bench/compare.py
//
// "profile" runs each phase once between callgrind dumps (CALLGRIND_DUMP_STATS_AT), so that
// `callgrind_annotate callgrind.out.PID.N` gives one instruction count per phase. The same
// source builds against an older kernel (KERNEL_SRC), whose internal functions share these
// names and leading parameters. valgrind 3.19 has no AVX-512: build the profiled binary for
// x86-64-v3 (AVX2).
#include <valgrind/callgrind.h>

#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <string>
#include <vector>

#include KERNEL_SRC

namespace {

template <typename T>
std::vector<T> Read(FILE* fh, size_t count) {
  std::vector<T> v(count);
  if (fread(v.data(), sizeof(T), count, fh) != count) {
    fprintf(stderr, "short read\n");
    std::exit(1);
  }
  return v;
}

template <typename X>
struct AlignedAlloc {
  using value_type = X;
  AlignedAlloc() = default;
  template <typename Y>
  AlignedAlloc(const AlignedAlloc<Y>&) {}
  X* allocate(size_t k) { return static_cast<X*>(std::aligned_alloc(64, (k * sizeof(X) + 63) / 64 * 64)); }
  void deallocate(X* p, size_t) { std::free(p); }
  bool operator==(const AlignedAlloc&) const { return true; }
  bool operator!=(const AlignedAlloc&) const { return false; }
};

double Median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  return v[v.size() / 2];
}

// The median wall-clock milliseconds of `reps` calls of fn.
template <typename Fn>
double MedianMs(int reps, Fn&& fn) {
  std::vector<double> ts;
  for (int r = 0; r < reps; ++r) {
    auto t0 = std::chrono::steady_clock::now();
    fn();
    ts.push_back(std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count());
  }
  return Median(ts);
}

}  // namespace

int main(int argc, char** argv) {
  if (argc < 3) {
    fprintf(stderr, "usage: %s scene.bin profile|time [repeats]\n", argv[0]);
    return 2;
  }
  FILE* fh = fopen(argv[1], "rb");
  if (!fh) return 1;
  auto hdr = Read<int64_t>(fh, 4);
  const int64_t n = hdr[0], K = hdr[3];
  const int W = static_cast<int>(hdr[1]), H = static_cast<int>(hdr[2]);
  const int64_t F = 4, HW = int64_t(W) * H;
  auto means2d = Read<float>(fh, 2 * n), conics = Read<float>(fh, 3 * n), opac = Read<float>(fh, n),
       feats = Read<float>(fh, 4 * n), depths = Read<float>(fh, n);
  auto rects = Read<int32_t>(fh, 4 * n);
  auto g_out = Read<float>(fh, HW * F), g_alpha = Read<float>(fh, HW);
  auto t_m = Read<float>(fh, K * n * 2), t_c = Read<float>(fh, K * n * 3), t_o = Read<float>(fh, K * n),
       t_f = Read<float>(fh, K * n * F);
  fclose(fh);

  // 64-byte aligned outputs, as XLA's buffers.
  std::vector<float, AlignedAlloc<float>> out(HW * F), final_t(HW), gm(2 * n), gc(3 * n), go(n), gf(F * n),
      d_out(K * HW * F), d_alpha(K * HW);
  std::vector<int32_t> last(HW), touched(n), order(n);
  auto forward = [&] {
    udgs::Forward<float, 4>(n, F, W, H, means2d.data(), conics.data(), opac.data(), feats.data(), depths.data(),
                            rects.data(), out.data(), final_t.data(), last.data(), touched.data(), order.data());
  };
  auto backward = [&] {
    udgs::Backward<float, 4>(n, F, W, H, means2d.data(), conics.data(), opac.data(), feats.data(), rects.data(),
                             order.data(), final_t.data(), last.data(), g_out.data(), g_alpha.data(), gm.data(),
                             gc.data(), go.data(), gf.data());
  };
  auto jvp = [&] {
    udgs::Jvp<float, 4>(n, F, K, W, H, means2d.data(), conics.data(), opac.data(), feats.data(), rects.data(),
                        order.data(), last.data(), t_m.data(), t_c.data(), t_o.data(), t_f.data(), d_out.data(),
                        d_alpha.data());
  };
  const int tiles_x = (W + 15) / 16, tiles_y = (H + 15) / 16;
  forward();  // warm up, and the residuals for the rest
  const std::string mode = argv[2];
  if (mode == "profile") {
    std::vector<int32_t> order2(n);
    CALLGRIND_ZERO_STATS;
    udgs::DepthOrder<float>(n, depths.data(), rects.data(), tiles_x, tiles_y, order2.data());
    CALLGRIND_DUMP_STATS_AT("sort");
#ifdef UDGS_OLD_KERNEL  // before the scratch buffers and the thread pool
    auto lists = udgs::BuildTileLists(order.data(), n, rects.data(), tiles_x, tiles_y);
    CALLGRIND_DUMP_STATS_AT("binning");
    auto splats = udgs::PrepareSplats(n, means2d.data(), conics.data(), opac.data(), order.data(), W, H);
    CALLGRIND_DUMP_STATS_AT("prepare");
    printf("intersections %zu\n", lists.ids.size());
#else
    udgs::Scratch scratch;
    auto lists = udgs::BuildTileLists(order.data(), n, rects.data(), tiles_x, tiles_y, scratch, false);
    CALLGRIND_DUMP_STATS_AT("binning");
#ifdef UDGS_PREPARE_SPLATS_BY_RECTS  // kernels since kernel-speed: all Gaussians with a tile, in index order
    udgs::PrepareSplats(n, means2d.data(), conics.data(), opac.data(), rects.data(), W, H, scratch, udgs::Pool(),
                        feats.data(), F);
#else
    udgs::PrepareSplats(n, means2d.data(), conics.data(), opac.data(), order.data(), W, H, scratch, udgs::Pool());
#endif
    CALLGRIND_DUMP_STATS_AT("prepare");
    printf("intersections %ld\n", long(lists.offsets[tiles_x * tiles_y]));
#endif
    forward();
    CALLGRIND_DUMP_STATS_AT("forward");
    backward();
    CALLGRIND_DUMP_STATS_AT("backward");
    jvp();
    CALLGRIND_DUMP_STATS_AT("jvp");
  } else if (mode == "dump") {  // every output, raw, for comparing two kernels
    backward();
    jvp();
    FILE* o = fopen(argv[3], "wb");
    auto put = [&](const auto& v) { fwrite(v.data(), sizeof(v[0]), v.size(), o); };
    put(out), put(final_t), put(last), put(touched), put(gm), put(gc), put(go), put(gf), put(d_out), put(d_alpha);
    fclose(o);
  } else if (mode == "phases") {  // wall-clock medians of the serial set-up phases (current kernel)
    const int reps = argc > 3 ? std::atoi(argv[3]) : 20;
    udgs::Scratch scratch;
    std::vector<int32_t> order2(n);
    auto med = [&](auto&& fn) { return MedianMs(reps, fn); };
    const double sort = med([&] {
      udgs::DepthOrder<float>(n, depths.data(), rects.data(), tiles_x, tiles_y, order2.data(), &scratch);
    });
    const double bin = med([&] { udgs::BuildTileLists(order.data(), n, rects.data(), tiles_x, tiles_y, scratch, false); });
    const double bin_g = med([&] { udgs::BuildTileLists(order.data(), n, rects.data(), tiles_x, tiles_y, scratch, true); });
    const double prep = med([&] {
      udgs::PrepareSplats(n, means2d.data(), conics.data(), opac.data(), rects.data(), W, H, scratch, udgs::Pool(),
                          feats.data(), F);
    });
    printf("sort %.3f ms  binning %.3f ms  binning+slots %.3f ms  prepare %.3f ms\n", sort, bin, bin_g, prep);
  } else {
    const int reps = argc > 3 ? std::atoi(argv[3]) : 20;
    auto timeit = [&](auto&& fn) { return MedianMs(reps, fn); };
    printf("forward %.2f ms  backward %.2f ms  jvp(K=%ld) %.2f ms\n", timeit(forward), timeit(backward), long(K),
           timeit(jvp));
  }
  double cs = 0;
  for (float v : out) cs += v;
  double gs = 0;
  for (float v : gm) gs += std::abs(v);
  double js = 0;
  for (float v : d_out) js += std::abs(v);
  printf("checksums out %.9g  |g means2d| %.9g  |d_out| %.9g\n", cs, gs, js);
  return 0;
}
