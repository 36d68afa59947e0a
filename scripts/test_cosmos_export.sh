#!/usr/bin/env bash
# End-to-end test of scripts/export_cosmos_encoder.py without Cosmos weights: build TorchScript
# stand-ins (scripts/cosmos_standin.py, 8x and 16x downsampling, with Cosmos's shape-dependent
# Haar patcher), check that a plain torch.onnx.export fails on one as it does on Cosmos, export
# each with the script (fixed batch 1, and a dynamic batch), and load and run every export
# through wmwatch's own loader (the check_encoder example).
#
# Outside the default test suite: it needs torch, which from PyPI is a large download (the
# wheel and its CUDA libraries, several GB on disk), installed once into .local/venv-torch.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup

VENV=.local/venv-torch
PY=$VENV/bin/python
if [ ! -x "$PY" ]; then
  python3 -m venv "$VENV"
fi
if ! "$PY" -c 'import torch, onnx, onnxruntime' 2>/dev/null; then
  # PyPI's default index only; onnxruntime from the wheel scripts/setup already downloaded.
  "$PY" -m pip install --quiet --disable-pip-version-check --find-links .local/onnxruntime \
    torch onnx==1.23.2 onnxruntime==1.31.1
fi

WORK=$(mktemp -d)
trap 'rm -rf "$WORK"' EXIT
cargo build --quiet -p wmwatch-encoder --example check_encoder
CHECK=target/debug/examples/check_encoder

for f in 8 16; do
  jit="$WORK/ci${f}/encoder.jit"
  "$PY" -W ignore scripts/cosmos_standin.py --out "$WORK/ci${f}" --downsample "$f"
  lh=$((128 / f))

  if [ "$f" = 8 ]; then
    echo "== a plain export must fail on the shape-dependent patcher"
    if "$PY" -W ignore scripts/export_cosmos_encoder.py --plain --jit "$jit" \
        --out "$WORK/plain.onnx" --height 128 --width 128 >"$WORK/plain.err" 2>&1; then
      echo "test_cosmos_export: FAIL: a plain export of the stand-in succeeded; it no longer reproduces the Cosmos problem" >&2
      exit 1
    fi
    grep -o "plain export failed: [^[]*" "$WORK/plain.err"
  fi

  for batch in 1 dynamic; do
    out="$WORK/standin-${f}x${f}-$batch.onnx"
    echo "== export, ${f}x downsampling, batch $batch"
    "$PY" -W ignore scripts/export_cosmos_encoder.py --jit "$jit" --out "$out" \
      --height 128 --width 128 --batch "$batch"
    echo "== wmwatch loader"
    want=1
    extra=()
    if [ "$batch" = dynamic ]; then want=4; extra=(--batch 4); fi
    "$CHECK" "$out" --height 128 --width 128 --downsample "$f" "${extra[@]}" | tee "$WORK/check.out"
    grep -q "latent shape \[$want, 16, $lh, $lh\]" "$WORK/check.out" || {
      echo "test_cosmos_export: FAIL: wmwatch did not produce [$want, 16, $lh, $lh] latents" >&2
      exit 1
    }
  done
done
echo "test_cosmos_export: PASS"
