#!/usr/bin/env bash
# Throughput benchmark on a GPU machine: install from wheels, run, write results.
#
# Usage (from the repository root, on a Linux machine with an NVIDIA GPU and CUDA 12 drivers):
#
#     bash bench/gpu_run.sh                 # bench/results/core_speed_gpu.{json,md}
#     bash bench/gpu_run.sh --batch 100000  # a larger batch
#
# It creates a virtual environment in .venv-gpu, installs jax with its CUDA 12 wheels
# ("jax[cuda12]", no system CUDA toolkit needed) and this package with the bench extras, prints
# the devices JAX sees, and runs bench/core_speed.py, the same benchmark as on the CPU. The
# kernels (`jaxqpso._kernels`) are plain jnp on every backend; on a GPU the tile programmes
# compile without the XLA:CPU emitter option that solver="swarm" uses on the CPU. The result
# files record the device, jax and jaxlib versions, dtype and batch.
#
# Environment: PYTHON (default python3), VENV (default .venv-gpu), SUFFIX (result file suffix,
# default _gpu). Offline machines: set PIP_FIND_LINKS to a wheel directory and PIP_NO_INDEX=1.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-python3}
VENV=${VENV:-.venv-gpu}
SUFFIX=${SUFFIX:-_gpu}
if [ ! -x "$VENV/bin/python" ]; then
  "$PYTHON" -m venv "$VENV"
fi
"$VENV/bin/python" -m pip install --upgrade pip wheel
"$VENV/bin/python" -m pip install "jax[cuda12]" optax chex
"$VENV/bin/python" -m pip install -e ".[test]" evosax
"$VENV/bin/python" -c "import jax; print(jax.devices()); assert jax.devices()[0].platform == 'gpu'"
"$VENV/bin/python" bench/core_speed.py --out "core_speed$SUFFIX" "$@"
echo "wrote bench/results/core_speed$SUFFIX.json and .md"
