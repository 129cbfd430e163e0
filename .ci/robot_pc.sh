#!/usr/bin/env bash
# CI, robot PC (docs/install.md, "A robot PC without JAX"): a fresh virtual environment with the documented robot
# install only (no JAX, no torch), in which train.predict, train.ros_bag and train.live (librealsense's
# software device) run an ONNX export on a real Cornell frame. The export is made first with the active
# (main) environment: the authors' SqueezeNet weights, imported and exported at their 300-px input.
# Run from .ci/run after the main tests; skips (exit 0) without ../shared, as the tests do (fails under CI=true).
set -euo pipefail
cd "$(dirname "$0")/.."
REPO=$(pwd)
SHARED=$(realpath -m "${JAXGRASP_SHARED:-../shared}")
FRAME=$SHARED/data/real/cornell/01
WEIGHTS=$SHARED/weights/squeezenet_cornell_epoch_44_iou_0.81_statedict.pt
# A skip outside CI; under CI=true (tests/needs.py's rule) a failure, with the same one line.
skipped() { if [[ ${CI:-} =~ ^(1|[Tt]rue|TRUE|yes)$ ]]; then echo "robot_pc: FAILED (CI=true): $1" >&2; exit 1; fi
            echo "robot_pc: SKIPPED: $1"; }
if [[ ! -f $FRAME/pcd0100d.tiff || ! -f $WEIGHTS ]]; then
    skipped "the real frame and weights are not at $SHARED (set JAXGRASP_SHARED)"
    exit 0
fi
WORK=$(mktemp -d)
trap 'rm -rf "$WORK"' EXIT
start=$SECONDS

# 1. The export, with the main environment (JAX, torch, onnx).
# import_torch records the authors' input spec (a 300 px depth crop at 300 px) with the checkpoint.
python -m train.import_torch --state-dict "$WEIGHTS" --out "$WORK/authors.ckpt" > /dev/null
python -m train.export --ckpt "$WORK/authors.ckpt" --format onnx --out "$WORK/authors.onnx" | grep parity

# 2. The robot PC: the documented robot install (docs/install.md), nothing else.
python3 -m venv "$WORK/robot"
ROBOT=$WORK/robot/bin/python
$ROBOT -m pip install -q --upgrade pip
$ROBOT -m pip install -q "$REPO[onnxruntime,ros,realsense]"
$ROBOT - <<'PY'
import importlib.util, sys
present = [m for m in ("jax", "jaxlib", "flax", "optax", "orbax", "grain", "torch") if importlib.util.find_spec(m)]
if present:
    sys.exit(f"robot_pc: the robot install pulled {present}")
print("robot_pc: robot venv has no jax, flax, optax, orbax, grain or torch")
PY
cd "$WORK"  # import jaxgrasp from the installed package, not the checkout; its console script runs the commands
JAXGRASP=$WORK/robot/bin/jaxgrasp
$JAXGRASP predict --export authors.onnx --depth "$FRAME/pcd0100d.tiff" --rgb "$FRAME/pcd0100r.png" --out predict
$JAXGRASP ros-bag --export authors.onnx --depth "$FRAME/pcd0100d.tiff" --rgb "$FRAME/pcd0100r.png" \
    --demo-bag camera --out grasps --png png
if rs_error=$($ROBOT -c "import pyrealsense2" 2>&1); then
    $JAXGRASP live --camera software --export authors.onnx --depth "$FRAME/pcd0100d.tiff" \
        --rgb "$FRAME/pcd0100r.png" --frames 3 --out live
    # a shipped model by name: its ONNX export, on onnxruntime (no JAX here)
    $JAXGRASP live --camera software --pretrained squeezenet-cornell-depth --depth "$FRAME/pcd0100d.tiff" \
        --rgb "$FRAME/pcd0100r.png" --frames 3 --out live-pretrained | grep "on onnxruntime"
    $JAXGRASP live --camera software --pretrained cbam-aspp-squeezenet-x3-cornell-rgb --flip-average \
        --depth "$FRAME/pcd0100d.tiff" --rgb "$FRAME/pcd0100r.png" --frames 3 --out live-ensemble | grep "on onnxruntime"
else
    skipped "train.live: pyrealsense2 does not import (libusb-1.0 missing?): ${rs_error##*$'\n'}"
fi
$JAXGRASP ros-bag --pretrained squeezenet-cornell-depth --depth "$FRAME/pcd0100d.tiff" --rgb "$FRAME/pcd0100r.png" \
    --demo-bag camera-pretrained --out grasps-pretrained | grep "on onnxruntime"
# the shipped RGB ensemble (three networks in one ONNX file), flip-averaged, as its registry figure was measured
ENSEMBLE=cbam-aspp-squeezenet-x3-cornell-rgb
$JAXGRASP predict --pretrained $ENSEMBLE --flip-average --rgb "$FRAME/pcd0100r.png" --out predict-ensemble \
    | grep "on onnxruntime"
$JAXGRASP ros-bag --pretrained $ENSEMBLE --flip-average --depth "$FRAME/pcd0100d.tiff" --rgb "$FRAME/pcd0100r.png" \
    --demo-bag camera-ensemble --out grasps-ensemble | grep "on onnxruntime"
echo "robot_pc: passed in $((SECONDS - start)) s"
