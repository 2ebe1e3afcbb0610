#!/usr/bin/env bash
# Throughput benchmark on a GPU machine: install from wheels, run, write results.
#
# Usage (from the repository root, on a Linux machine with an NVIDIA GPU and CUDA 12 drivers):
#
#     bash bench/gpu_run.sh            # full run: bench/results/throughput_gpu.{json,md}
#     bash bench/gpu_run.sh --quick    # smoke run
#
# It creates a virtual environment in .venv-gpu, installs jax with its CUDA 12 wheels
# ("jax[cuda12]", no system CUDA toolkit needed) and this package with the bench extras, prints
# the devices JAX sees, and runs bench/throughput.py. The result files record the device, jax and
# jaxlib versions, dtypes, batch sizes and settings. The issue's GPU target is >= 1,000,000
# segments/s at batch >= 100,000 (float32, default settings).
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
"$VENV/bin/python" bench/throughput.py "$@"
stem=throughput
case " $* " in *" --quick "*) stem=throughput_quick ;; esac
for ext in json md; do
  mv "bench/results/$stem.$ext" "bench/results/$stem$SUFFIX.$ext"
done
echo "wrote bench/results/$stem$SUFFIX.json and .md"
