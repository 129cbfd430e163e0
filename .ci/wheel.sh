#!/usr/bin/env bash
# CI, the package (docs/runtimes.md "A wheel"): `python -m build` makes the wheel and the sdist; both must
# hold the shipped models, their ONNX exports and licences and the launch file, and the wheel no top-level
# package but jaxgrasp (no `train`). Then, in a fresh virtual environment with the wheel alone (no clone on
# the path), `pip install jaxgrasp-*.whl[onnxruntime]` and the console script detects grasps on a frame
# with a shipped model by name, without the network (unshare -n where it is allowed). Run from .ci/run.
set -euo pipefail
cd "$(dirname "$0")/.."
REPO=$(pwd)
SHARED=$(realpath -m "${JAXGRASP_SHARED:-../shared}")
WORK=$(mktemp -d)
trap 'rm -rf "$WORK"' EXIT
start=$SECONDS

python -m pip install -q build
python -m build --outdir "$WORK/dist" "$REPO" > "$WORK/build.log" 2>&1 || { tail -30 "$WORK/build.log"; exit 1; }
python - "$WORK/dist" <<'PY'
import glob, sys, tarfile, zipfile
dist = sys.argv[1]
SHIPPED = ["pretrained/squeezenet-cornell-depth.npz", "pretrained/squeezenet-cornell-depth.onnx",
           "pretrained/squeezenet-cornell-depth.onnx.json", "pretrained/LICENSE-squeezenet-cornell-depth.txt",
           "pretrained/cbam-aspp-squeezenet-cornell-rgb.npz", "pretrained/cbam-aspp-squeezenet-cornell-rgb.onnx",
           "pretrained/cbam-aspp-squeezenet-cornell-rgb.onnx.json", "pretrained/cbam-aspp-squeezenet-cornell-rgb.int8.onnx",
           "pretrained/cbam-aspp-squeezenet-cornell-rgb.int8.onnx.json",
           "pretrained/cbam-aspp-squeezenet-x3-cornell-rgb.npz", "pretrained/cbam-aspp-squeezenet-x3-cornell-rgb.onnx",
           "pretrained/cbam-aspp-squeezenet-x3-cornell-rgb.onnx.json", "ros/launch/grasp_detector.launch.py"]
wheel = zipfile.ZipFile(glob.glob(f"{dist}/jaxgrasp-*.whl")[0]).namelist()
top = sorted({n.split("/")[0] for n in wheel if not n.split("/")[0].endswith(".dist-info")})
if top != ["jaxgrasp"]:
    sys.exit(f"wheel: top-level packages {top}, expected ['jaxgrasp'] only (no train)")
sdist = tarfile.open(glob.glob(f"{dist}/jaxgrasp-*.tar.gz")[0]).getnames()
for what, names, prefix in (("wheel", wheel, "jaxgrasp/"), ("sdist", sdist, "jaxgrasp-0.1.0/jaxgrasp/")):
    missing = [f for f in SHIPPED if prefix + f not in names]
    if missing:
        sys.exit(f"{what}: lacks {missing}")
if not any(n.endswith(".dist-info/licenses/LICENSE") for n in wheel):
    sys.exit("wheel: no LICENSE in its dist-info")
if "jaxgrasp = jaxgrasp.commands:main" not in zipfile.ZipFile(glob.glob(f"{dist}/jaxgrasp-*.whl")[0]).read(
        [n for n in wheel if n.endswith("entry_points.txt")][0]).decode():
    sys.exit("wheel: no `jaxgrasp` console script")
print(f"wheel: jaxgrasp only, {len(wheel)} files with the shipped models, exports, licences and launch file; "
      f"sdist: {len(sdist)} files")
PY

python3 -m venv "$WORK/venv"
VENV=$WORK/venv/bin
$VENV/python -m pip install -q --upgrade pip
WHEEL=$(ls "$WORK"/dist/jaxgrasp-*.whl)
$VENV/python -m pip install -q "$WHEEL[onnxruntime]"
echo "wheel: pip install $(basename "$WHEEL")'[onnxruntime]' in a fresh venv"
cd "$WORK"  # nothing of the clone on the path
if $VENV/python -c "import train" 2> /dev/null; then
    echo "wheel: a top-level train is importable from the install"; exit 1
fi
OFFLINE=()
if unshare -n true 2> /dev/null; then OFFLINE=(unshare -n); fi
FRAME=$SHARED/data/real/cornell/01
if [[ -f $FRAME/pcd0100r.png ]]; then
    INPUT=(--rgb "$FRAME/pcd0100r.png")
else
    INPUT=()  # no ../shared: the command's own synthetic scene
fi
"${OFFLINE[@]}" $VENV/jaxgrasp predict --pretrained cbam-aspp-squeezenet-cornell-rgb "${INPUT[@]}" --out "$WORK/predict" \
    | tee "$WORK/predict.log"
grep -q "on onnxruntime (the fastest runtime installed)" "$WORK/predict.log"
ls "$WORK"/predict/*.grasps.json > /dev/null
echo "wheel: passed in $((SECONDS - start)) s (${OFFLINE[*]:-network not cut: unshare -n refused})"
