#!/usr/bin/env bash
# The prepared GPU check of issue 13: parity tests on CUDA and the backend throughput benchmark,
# in one call of the device tool (under 8 minutes on one GPU). Prepare once, on this machine:
#
#     bash benchmarks/gpu_check.sh --fetch      # pyfftw wheel for the GPU image's Python into .device_wheels/
#
# then run there (the device tool: command "bash benchmarks/gpu_check.sh", carry [".device_wheels"],
# timeout_s 590; the three steps are capped at 200 + 90 + 270 s). Results land in $OUT (default
# out/gpu_check): nvidia_smi.txt, parity.txt, lubrication_device.md, backends_gpu.md / .json,
# bench_log.txt. The GPU image has torch, numba,
# numpy, scipy, h5py and pytest; it lacks pyfftw (the numba backend's FFTs), which comes from the
# carried wheel.
set -uo pipefail
cd "$(dirname "$0")/.."
if [ "${1:-}" = "--fetch" ]; then
    mkdir -p .device_wheels
    exec python3 -m pip download "pyfftw==0.15.1" --python-version 3.12 --platform manylinux2014_x86_64 \
        --only-binary=:all: --no-deps -d .device_wheels
fi
OUT=${OUT:-out/gpu_check}
mkdir -p "$OUT"
PY=${PYTHON:-python3}
if ! $PY -c "import pyfftw" 2>/dev/null; then
    $PY -m pip install -q --no-index --no-deps --target /tmp/suspflow_pylib .device_wheels/*.whl \
        || { echo "no pyfftw wheel for this Python in .device_wheels (bash benchmarks/gpu_check.sh --fetch)"; exit 2; }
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
#    CUDA rows on the 2-core CPU of 2026-12-24)
timeout 90 $PY benchmarks/bench_lubrication_device.py --sizes 1000 6875 27500 --repeat 2 \
    --out "$OUT/lubrication_device.md" > "$OUT/lubrication_log.txt" 2>&1
echo "lubrication benchmark exit $?"; cat "$OUT/lubrication_device.md" 2>/dev/null || tail -20 "$OUT/lubrication_log.txt"
# 3. throughput, numba-CPU vs torch-CPU vs torch-CUDA (f64, f32), N = 300 .. 6875 and 27500 on the GPU
timeout 270 $PY benchmarks/bench_backends.py --budget 230 --seconds 2 --gpu-large 27500 55000 \
    --out "$OUT/backends_gpu.md" > "$OUT/bench_log.txt" 2>&1
echo "benchmark exit $?"; cat "$OUT/backends_gpu.md" 2>/dev/null || tail -20 "$OUT/bench_log.txt"
