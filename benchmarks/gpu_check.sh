#!/usr/bin/env bash
# GPU check of the torch backend, for a machine with an NVIDIA GPU and this project installed
# (activate its environment first, `. .venv/bin/activate`, or name the interpreter: PYTHON=/path/python):
#
#     bash benchmarks/gpu_check.sh
#
# runs, from the repository root, the torch backend's parity tests with CUDA among their devices,
# the lubrication operator benchmark (host, torch-CPU, torch-CUDA) and the backend throughput benchmark
# (numba-CPU, torch-CPU, torch-CUDA in float64 and float32). Under 8 minutes on one recent GPU; the three
# steps stop after 200, 90 and 270 s at the latest. Results go to $OUT (default out/gpu_check):
# nvidia_smi.txt, parity.txt, lubrication_device.md, backends_gpu.md / .json, bench_log.txt.
# Without a usable GPU it stops at once with one line on stderr and exit status 2, writing nothing.
#
# A GPU machine whose Python lacks pyfftw (the numba backend's FFTs) and cannot reach a package index can
# take pyfftw's wheel from .device_wheels/: fetch it on a connected machine, for the GPU machine's Python
# version (default: this machine's python3), and copy .device_wheels/ along with the repository:
#
#     bash benchmarks/gpu_check.sh --fetch [3.12]
set -uo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
if [ "${1:-}" = "--fetch" ]; then
    VER=${2:-$($PY -c 'import sys; print(f"{sys.version_info[0]}.{sys.version_info[1]}")')}
    mkdir -p .device_wheels
    exec $PY -m pip download "pyfftw==0.15.1" --python-version "$VER" --platform manylinux2014_x86_64 \
        --only-binary=:all: --no-deps -d .device_wheels
fi
if [ $# -gt 0 ]; then
    echo "gpu_check.sh: error: unknown argument '$1'; allowed: none (run the check) or --fetch [PYTHON_VERSION]" >&2
    exit 2
fi
if ! command -v nvidia-smi >/dev/null 2>&1 || ! nvidia-smi -L >/dev/null 2>&1; then
    echo "gpu_check.sh: error: no NVIDIA GPU on this machine (nvidia-smi finds none); run the check on a machine with a CUDA GPU" >&2
    exit 2
fi
if ! why=$($PY -c "import torch
if not torch.cuda.is_available():
    print(f'torch {torch.__version__} sees no CUDA device (a CPU-only build, or CUDA_VISIBLE_DEVICES hides the GPU)')
    raise SystemExit(1)" 2>&1); then
    echo "gpu_check.sh: error: ${why##*$'\n'}; install PyTorch's CUDA build (README, torch) and make the GPU visible" >&2
    exit 2
fi
OUT=${OUT:-out/gpu_check}
mkdir -p "$OUT"
if ! $PY -c "import pyfftw" 2>/dev/null; then
    $PY -m pip install -q --no-index --no-deps --target /tmp/suspflow_pylib .device_wheels/*.whl \
        || { echo "gpu_check.sh: error: this Python has no pyfftw and .device_wheels/ has no wheel for it (bash benchmarks/gpu_check.sh --fetch VERSION on a connected machine)" >&2; exit 2; }
    export PYTHONPATH=/tmp/suspflow_pylib
fi
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}"
export SUSPFLOW_FFTW_WISDOM=/tmp/suspflow_wisdom
{ nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv; $PY -c "import torch, numba, numpy; \
print('torch', torch.__version__, 'cuda', torch.version.cuda, torch.cuda.is_available(), 'numba', numba.__version__, \
'numpy', numpy.__version__)"; } > "$OUT/nvidia_smi.txt" 2>&1
cat "$OUT/nvidia_smi.txt"
# 1. parity on CUDA (float64 against numba, contacts, Newton and the lubricated solve; float32 measured),
#    bad-input errors: 1-2 minutes
timeout 200 $PY -m pytest -q -p no:cacheprovider tests/particles/test_torch_backend.py tests/particles/test_torch_effects.py \
    tests/particles/test_torch_lubrication.py -rA > "$OUT/parity.txt" 2>&1
echo "parity tests exit $?"; tail -3 "$OUT/parity.txt"
# 2. the lubrication operator: assembly and application, host vs torch-CPU vs torch-CUDA (52 s without the
#    CUDA rows on a 2-core CPU)
timeout 90 $PY benchmarks/bench_lubrication_device.py --sizes 1000 6875 27500 --repeat 2 \
    --out "$OUT/lubrication_device.md" > "$OUT/lubrication_log.txt" 2>&1
echo "lubrication benchmark exit $?"; cat "$OUT/lubrication_device.md" 2>/dev/null || tail -20 "$OUT/lubrication_log.txt"
# 3. throughput, numba-CPU vs torch-CPU vs torch-CUDA (f64, f32), N = 300 .. 6875 and 27500 on the GPU
timeout 270 $PY benchmarks/bench_backends.py --budget 230 --seconds 2 --gpu-large 27500 55000 \
    --out "$OUT/backends_gpu.md" > "$OUT/bench_log.txt" 2>&1
echo "benchmark exit $?"; cat "$OUT/backends_gpu.md" 2>/dev/null || tail -20 "$OUT/bench_log.txt"
