#!/usr/bin/env bash
# The device check: one run on a GPU machine (one NVIDIA GPU, Python with a CUDA build of torch and nvcc, no
# package registry) that returns every number it can, even when part of it fails: gsplat's CUDA build, the
# GPU timings (bench/bench_device.py) and the CUDA tests, each under its own time limit.
#
#   bash bench/device_check.sh                              on the GPU machine, from the repository root
#   bash bench/device_check.sh --rehearse                   on a CPU machine: the same steps top to bottom,
#   bash bench/device_check.sh --rehearse --fail-gsplat-build    CPU device, --quick sizes, the CUDA tests
#                                                           in their CPU stand-in mode (and an injected
#                                                           gsplat build failure)
#
# Results go to $OUT when it is set, else results/bench: device.json / device.md (rewritten after every
# timing section), gsplat_build.json (the build's seconds and outcome), device_check.json (each step's exit
# status and seconds, the total), and the three steps' logs.
#
# Time limits: gsplat build 240 s, timings 150 s, CUDA tests 120 s (each test at most 60 s), plus ~20 s of
# setup: at most ~530 s even when every step runs into its limit, under the 9 minutes the run may take.
# A failed or timed-out build disables gsplat for the rest of the run (GSREALBLUR_GSPLAT=0: nothing tries to
# import it again, which would restart the build), and the run says so. The build folder is fixed and
# git-ignored (.torch_extensions/), so a second run on the same machine reuses a finished build.
#
# The machine needs two wheels the project uses that it may not have; fetch them once where pip can reach
# the package index, from the repository root (.whl/ is git-ignored), and bring .whl/ along:
#   python3 -m pip download --no-deps --only-binary=:all: --python-version 3.12 --implementation cp \
#       --platform manylinux_2_28_x86_64 --platform manylinux_2_17_x86_64 --platform manylinux2014_x86_64 -d .whl pycolmap==4.2.1
#   python3 -m pip download --no-deps -d .whl gsplat==1.5.3
# (pycolmap: the 3DGS trainer reads COLMAP models; gsplat: the CUDA rasterizer, pure Python, built with nvcc
# on first use.)
set -uo pipefail
cd "$(dirname "$0")/.."
REHEARSE=0
FAIL_BUILD=0
for arg in "$@"; do
    case "$arg" in
        --rehearse) REHEARSE=1 ;;
        --fail-gsplat-build) FAIL_BUILD=1 ;;
        *) echo "device_check.sh: unknown argument '$arg' (expected --rehearse, --fail-gsplat-build)" >&2; exit 2 ;;
    esac
done
OUT_DIR=${OUT:-results/bench}
mkdir -p "$OUT_DIR"
OUT_DIR=$(cd "$OUT_DIR" && pwd)
export GSREALBLUR_BENCH_OUT="$OUT_DIR"  # bench_device.py writes device.json/.md there after every section
start=$(date +%s)
log() { echo "[device_check $(date +%T)] $*"; }
elapsed() { printf '%.2f' "$(echo "$(date +%s.%N) - $1" | bc)"; }  # seconds since $1, a JSON number
PY=python3
[ "$REHEARSE" = 1 ] && [ -x .venv/bin/python ] && PY=.venv/bin/python

if compgen -G ".whl/*.whl" >/dev/null; then
    site=$(mktemp -d)
    "$PY" -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade --target "$site" .whl/*.whl \
        || log "installing .whl/ failed: the steps below run with what the machine has"
    export PYTHONPATH="$PWD/src:$site${PYTHONPATH:+:$PYTHONPATH}"
else
    export PYTHONPATH="$PWD/src${PYTHONPATH:+:$PYTHONPATH}"
fi
export PYTHONUNBUFFERED=1
# gsplat's JIT build: only this card's architecture, all cores
export TORCH_CUDA_ARCH_LIST="${TORCH_CUDA_ARCH_LIST:-$("$PY" -c 'import torch; print("%d.%d" % torch.cuda.get_device_capability())' 2>/dev/null || echo 9.0)}"
export MAX_JOBS="${MAX_JOBS:-$(nproc)}"
export TORCH_EXTENSIONS_DIR="$PWD/.torch_extensions"
export GSREALBLUR_NATIVE=0  # the CPU sides of the comparisons use the pure-torch composite (no C++ build here)

log "machine: $(nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader 2>&1 | head -1)"
"$PY" - <<'EOF'
import platform, torch
print("python", platform.python_version(), "torch", torch.__version__, "cuda", torch.version.cuda, "gpu", torch.cuda.get_device_name(0) if torch.cuda.is_available() else None)
for name in ("pycolmap", "gsrealblur"):
    try:
        mod = __import__(name)
        print(name, getattr(mod, "__version__", "?"), "imports")
    except Exception as exc:
        print(name, "does not import:", exc)
EOF

steps_json=""
step_done() {  # name rc seconds: one entry of device_check.json
    steps_json="${steps_json:+$steps_json, }\"$1\": {\"rc\": $2, \"seconds\": $3, \"timed_out\": $([ "$2" = 124 ] && echo true || echo false)}"
}

# 1. gsplat's CUDA extension, built once under its own limit; its seconds and outcome in gsplat_build.json
if [ "$REHEARSE" = 1 ] && [ "$FAIL_BUILD" = 1 ]; then
    BUILD='import sys; print("rehearsal: an injected gsplat build failure"); sys.exit(1)'
elif [ "$REHEARSE" = 1 ]; then
    BUILD='print("rehearsal on the CPU: no gsplat build (the torch rasterizer runs)")'
else
    BUILD='from gsplat.cuda import _backend
ok = _backend._C is not None
print("gsplat CUDA extension ready:", ok)
raise SystemExit(0 if ok else 1)'
fi
log "gsplat: building its CUDA extension (TORCH_CUDA_ARCH_LIST=$TORCH_CUDA_ARCH_LIST, MAX_JOBS=$MAX_JOBS, TORCH_EXTENSIONS_DIR=$TORCH_EXTENSIONS_DIR)"
t0=$(date +%s.%N)
timeout 240 "$PY" -c "$BUILD" 2>&1 | tee "$OUT_DIR/gsplat_build.log"
build_rc=${PIPESTATUS[0]}
build_s=$(elapsed "$t0")
step_done gsplat_build "$build_rc" "$build_s"
if [ "$build_rc" = 0 ]; then
    reason=""
    ok=true
else
    ok=false
    reason=$([ "$build_rc" = 124 ] && echo "timed out after 240 s" || echo "exit status $build_rc: $(tail -1 "$OUT_DIR/gsplat_build.log" | tr -d '"\\')")
    export GSREALBLUR_GSPLAT=0
    log "gsplat build failed ($reason): gsplat is disabled for the rest of the run, the torch rasterizer runs on the device instead"
fi
echo "{\"ok\": $ok, \"seconds\": $build_s, \"reason\": \"$reason\", \"rehearsal\": $([ "$REHEARSE" = 1 ] && echo true || echo false)}" > "$OUT_DIR/gsplat_build.json"

# 2. timings (each section saved as soon as it ends)
log "timings (bench/bench_device.py)"
BENCH_ARGS=(--gsplat-build "$OUT_DIR/gsplat_build.json")
[ "$REHEARSE" = 1 ] && BENCH_ARGS+=(--device cpu --quick)
t0=$(date +%s.%N)
timeout 150 "$PY" bench/bench_device.py "${BENCH_ARGS[@]}" 2>&1 | tee "$OUT_DIR/bench_device.log"
bench_rc=${PIPESTATUS[0]}
step_done timings "$bench_rc" "$(elapsed "$t0")"

# 3. the CUDA tests (CPU stand-in mode in a rehearsal), each test under 60 s (tests/conftest.py)
log "CUDA tests"
export GSREALBLUR_TEST_TIMEOUT=60
[ "$REHEARSE" = 1 ] && export GSREALBLUR_CUDA_TESTS_DEVICE=cpu
t0=$(date +%s.%N)
timeout 120 "$PY" -m pytest -q -rs -p no:cacheprovider tests/test_cuda.py "tests/test_rasterize.py::test_parity_with_gsplat" 2>&1 | tee "$OUT_DIR/cuda_tests.log"
test_rc=${PIPESTATUS[0]}
step_done cuda_tests "$test_rc" "$(elapsed "$t0")"

total=$(( $(date +%s) - start ))
echo "{\"rehearsal\": $([ "$REHEARSE" = 1 ] && echo true || echo false), \"injected_build_failure\": $([ "$FAIL_BUILD" = 1 ] && echo true || echo false), \"steps\": {$steps_json}, \"total_seconds\": $total}" > "$OUT_DIR/device_check.json"
log "done in $total s (build rc $build_rc, timings rc $bench_rc, tests rc $test_rc); results in $OUT_DIR"
exit $(( bench_rc || test_rc ))
