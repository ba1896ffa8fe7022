#!/usr/bin/env bash
# The one prepared check of the CUDA rasterizer on a GPU machine.
#
#   OUT=/some/dir bash experiments/gpu_check.sh        # from the repository root
#
# Steps (each logged; a one-line verdict per step goes to $OUT/summary.txt):
#   0. machine: nvidia-smi, compute capability, driver CUDA version, nvcc version;
#   1. JAX with CUDA: kept if JAX already sees a GPU, else `pip install "jax[cuda13]==<jax>"`
#      (driver >= 13) or `jax[cuda12]` (offline: set WHEELHOUSE=/dir/with/wheels);
#   2. build: `pip install -e .` with CUDAARCHS set to this GPU only (faster), then checks
#      that _rasterizer_cuda imports and is registered (HAS_CUDA);
#   3. tests: tests/test_cuda.py (CPU vs CUDA, values and gradients), then tests/test_render.py
#      (whose `render` now runs on the GPU against the dense reference);
#   4. timings: `python -m experiments.bench_render --gpu` if it exists, and a small
#      forward / forward+backward timing of `render` at 640x480 (GPU and CPU) -> timing.json.
# Exit status: 0 all good, 1 a step failed, 2 no GPU here (nothing installed or run).
set -u
cd "$(dirname "$0")/.."
OUT=${OUT:-$PWD/gpu_check_out}
mkdir -p "$OUT"
exec > >(tee -a "$OUT/gpu_check.log") 2>&1
: > "$OUT/summary.txt"
FAILED=0
verdict() { echo "$1: $2" | tee -a "$OUT/summary.txt"; }
fail() { verdict "$1" "FAILED $2"; FAILED=1; }
T0=$(date +%s)
elapsed() { echo $(( $(date +%s) - T0 ))s; }

# --- 0. machine -------------------------------------------------------------------------
if ! nvidia-smi > "$OUT/nvidia-smi.txt" 2>&1; then
  verdict machine "no GPU (nvidia-smi failed): nothing to check here"
  exit 2
fi
CC=$(nvidia-smi --query-gpu=compute_cap --format=csv,noheader | head -1 | tr -d ' .')
GPU=$(nvidia-smi --query-gpu=name --format=csv,noheader | head -1)
DRIVER_CUDA=$(grep -o "CUDA Version: [0-9.]*" "$OUT/nvidia-smi.txt" | awk '{print $3}')
NVCC_CUDA=$(nvcc --version 2>/dev/null | grep -o "release [0-9.]*" | awk '{print $2}')
verdict machine "$GPU sm_$CC, driver CUDA $DRIVER_CUDA, nvcc ${NVCC_CUDA:-none}"
if [ -n "$NVCC_CUDA" ] && [ "${DRIVER_CUDA%%.*}" -lt "${NVCC_CUDA%%.*}" ]; then
  verdict warning "nvcc $NVCC_CUDA is newer than the driver (CUDA $DRIVER_CUDA): the statically linked cudart will refuse to run (cudaErrorInsufficientDriver); use a toolkit <= the driver"
fi

if [ -f .venv/bin/activate ]; then . .venv/bin/activate; fi
PY=${PYTHON:-python3}
PIP="$PY -m pip --disable-pip-version-check"
if [ -n "${WHEELHOUSE:-}" ]; then PIP_SRC="--no-index --find-links $WHEELHOUSE"; else PIP_SRC="--retries 1 --timeout 20"; fi

# --- 1. JAX with CUDA -------------------------------------------------------------------
has_gpu() { $PY -c "import jax, sys; sys.exit(0 if jax.devices('gpu') else 1)" > /dev/null 2>&1; }
if ! $PY -c "import jax" 2>/dev/null; then
  echo "jax missing: installing the project's dependencies"
  timeout 600 $PIP install $PIP_SRC -e ".[test]" || true
fi
if ! has_gpu; then
  JAXV=$($PY -c "import jax; print(jax.__version__)")
  if [ "${DRIVER_CUDA%%.*}" -ge 13 ]; then EXTRAS="cuda13 cuda12"; else EXTRAS="cuda12"; fi
  for extra in $EXTRAS; do
    echo "installing jax[$extra]==$JAXV"
    timeout 600 $PIP install $PIP_SRC "jax[$extra]==$JAXV" && has_gpu && break
  done
fi
if has_gpu; then
  verdict jax "$($PY -c "import jax; print(jax.__version__, jax.devices('gpu'))") ($(elapsed))"
else
  fail jax "no GPU visible to JAX after installing jax[cuda*] (offline? set WHEELHOUSE)"
  exit 1
fi

# --- 2. build ---------------------------------------------------------------------------
BUILD_FLAGS=""
$PY -c "import scikit_build_core" 2>/dev/null && BUILD_FLAGS="--no-build-isolation"
B0=$(date +%s)
if CUDAARCHS="$CC" CMAKE_BUILD_PARALLEL_LEVEL=$(nproc) timeout 900 $PIP install $BUILD_FLAGS -v -e . > "$OUT/build.log" 2>&1; then
  verdict build "ok in $(( $(date +%s) - B0 ))s (CUDAARCHS=$CC)"
else
  fail build "(see build.log)"
  tail -40 "$OUT/build.log"
  exit 1
fi
grep -E "CUDA rasterizer|nvcc not found" "$OUT/build.log" | tee -a "$OUT/summary.txt"
if $PY -c "import sys, udgs_jax.splatting; m = sys.modules['udgs_jax.splatting.rasterize']; sys.exit(0 if m.HAS_CUDA else 1)"; then
  verdict cuda_module "registered for platform CUDA"
else
  fail cuda_module "_rasterizer_cuda did not load"
fi

# --- 3. tests ---------------------------------------------------------------------------
if timeout 900 $PY -m pytest tests/test_cuda.py -v -rs --junitxml="$OUT/test_cuda.xml" > "$OUT/test_cuda.txt" 2>&1; then
  verdict test_cuda "$(tail -1 "$OUT/test_cuda.txt")"
else
  fail test_cuda "$(tail -1 "$OUT/test_cuda.txt")"
fi
if grep -q "skipped" "$OUT/test_cuda.txt" && grep -q "no GPU visible" "$OUT/test_cuda.txt"; then
  fail test_cuda "the GPU tests were skipped although a GPU is here"
fi
if [ -f tests/test_render.py ]; then
  if timeout 600 $PY -m pytest tests/test_render.py -q -x > "$OUT/test_render_gpu.txt" 2>&1; then
    verdict test_render_on_gpu "$(tail -1 "$OUT/test_render_gpu.txt")"
  else
    fail test_render_on_gpu "$(tail -1 "$OUT/test_render_gpu.txt")"
  fi
fi

# --- 4. timings -------------------------------------------------------------------------
if [ -f experiments/bench_render.py ]; then
  if timeout 600 $PY -m experiments.bench_render --gpu > "$OUT/bench_render.txt" 2>&1; then
    verdict bench_render "ok (bench_render.txt)"
  else
    fail bench_render "(bench_render.txt)"
  fi
  mkdir -p "$OUT/results" && cp -r experiments/results/. "$OUT/results/" 2>/dev/null
fi
timeout 600 $PY - "$OUT/timing.json" <<'EOF' > "$OUT/timing.txt" 2>&1 && verdict timing "$(tail -1 "$OUT/timing.txt")" || fail timing "(timing.txt)"
import json, sys, time
import jax, jax.numpy as jnp, numpy as np
from udgs_jax import Camera, render

cam = Camera(fx=525.0, fy=525.0, cx=319.5, cy=239.5, width=640, height=480)

def scene(n, seed=0):
    rng = np.random.default_rng(seed)
    means = np.c_[rng.uniform(-1.5, 1.5, (n, 2)), rng.uniform(1.0, 5.0, (n, 1))]
    return tuple(np.asarray(a, np.float32) for a in (
        means, rng.uniform(0.005, 0.05, (n, 3)), rng.normal(size=(n, 4)), rng.uniform(0, 1, (n, 3)),
        rng.uniform(0.2, 0.95, n)))

def loss(*a):
    out = render(*a, cam, jnp.eye(4, dtype=jnp.float32))
    return jnp.mean(out.color) + jnp.mean(out.depth)

fwd = jax.jit(lambda *a: render(*a, cam, jnp.eye(4, dtype=jnp.float32)).color)
bwd = jax.jit(jax.grad(loss, argnums=(0, 1, 2, 3, 4)))

def timeit(f, args, reps):
    jax.block_until_ready(f(*args))
    ts = []
    for _ in range(reps):
        t = time.perf_counter(); jax.block_until_ready(f(*args)); ts.append(time.perf_counter() - t)
    return 1e3 * float(np.median(ts))

rows = []
for dev_name in ("gpu", "cpu"):
    dev = jax.devices(dev_name)[0]
    for n in ((10_000, 100_000, 300_000) if dev_name == "gpu" else (10_000, 100_000)):
        args = jax.device_put(scene(n), dev)
        with jax.default_device(dev):
            reps = 20 if dev_name == "gpu" else 3
            row = dict(device=str(dev), n=n, width=cam.width, height=cam.height,
                       forward_ms=timeit(fwd, args, reps), forward_backward_ms=timeit(bwd, args, reps))
        print(row, flush=True)
        rows.append(row)
json.dump(rows, open(sys.argv[1], "w"), indent=1)
print("; ".join("%s N=%d: fwd %.2f ms, fwd+bwd %.2f ms" % (r["device"], r["n"], r["forward_ms"],
                 r["forward_backward_ms"]) for r in rows if r["n"] == 100_000))
EOF

verdict total "$(elapsed), $([ $FAILED = 0 ] && echo all ok || echo SOME STEPS FAILED)"
exit $FAILED
