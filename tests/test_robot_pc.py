"""A robot PC without JAX (issue 19, section 3): the base install holds only the robot-side dependencies,
and the robot-side modules and commands import and run with the training stack hidden. (.ci/robot_pc.sh
checks the same in a fresh virtual environment with the documented robot install.)"""

import json
import pathlib

import pytest
from needs import absent
from robot_fixtures import REPO, camera_frames, tiny_export

from without_jax import HIDDEN, TORCH, run_without_jax

ROBOT_MODULES = ["jaxgrasp.detect", "jaxgrasp.frames", "jaxgrasp.decode", "jaxgrasp.export_runtime", "jaxgrasp.robot",
                 "jaxgrasp.camera_grasps", "jaxgrasp.ros", "jaxgrasp.ros.bag", "jaxgrasp.ros.node",
                 "jaxgrasp.realsense", "train.model_args", "train.predict", "train.ros_bag", "train.live"]


def test_base_dependencies_are_the_robot_side_minimum():
    tomllib = pytest.importorskip("tomllib")  # Python 3.11+
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    name = lambda spec: spec.split(">")[0].split("=")[0].split("[")[0].strip()  # noqa: E731
    assert sorted(map(name, project["dependencies"])) == ["numpy", "opencv-python-headless", "scipy"]
    extras = {k: set(map(name, v)) for k, v in project["optional-dependencies"].items()}
    assert {"jax", "flax", "optax", "orbax-checkpoint", "grain"} <= extras["train"]
    assert extras["onnxruntime"] == {"onnxruntime"} and extras["ros"] == {"rosbags"}
    assert extras["realsense"] == {"pyrealsense2"}
    install = (REPO / "docs" / "install.md").read_text()  # the docs site's install page (README links to it)
    assert "pip install '.[onnxruntime,ros,realsense]'" in install  # the robot PC's one command
    assert ".ci/robot_pc.sh" in (REPO / ".ci" / "run").read_text()


def test_robot_side_runs_with_the_training_stack_hidden(tmp_path):
    """An ONNX-only robot PC: JAX and its stack, torch and safetensors all refused at import. Every robot-side
    module imports and the commands run on an ONNX export without even trying one of them (a caught import
    counts too); only `ros_bag --ckpt` reaches for JAX, and says which install it needs."""
    pytest.importorskip("rosbags")
    pytest.importorskip("onnxruntime")
    frames, _ = camera_frames(1)
    import numpy as np

    np.save(tmp_path / "depth.npy", frames[0][0])
    export = tiny_export("onnx")
    assert export.suffix == ".onnx"
    code = f"""
import importlib, json
for name in {ROBOT_MODULES!r}:
    importlib.import_module(name)
from train import predict, ros_bag, live
rc = {{}}
rc["predict"] = predict.main(["--export", {str(export)!r}, "--depth", {str(tmp_path / 'depth.npy')!r},
                              "--out", {str(tmp_path / 'predict')!r}])
rc["ros_bag"] = ros_bag.main(["--export", {str(export)!r}, "--threshold=-inf", "--demo-frames", "1",
                              "--demo-bag", {str(tmp_path / 'camera')!r}, "--out", {str(tmp_path / 'grasps')!r}])
try:
    import pyrealsense2
    no_realsense = None
except ImportError as e:
    no_realsense = str(e)
else:
    rc["live"] = live.main(["--camera", "software", "--export", {str(export)!r}, "--frames", "1",
                            "--out", {str(tmp_path / 'live')!r}])
refused = sorted(set(REFUSED))
del REFUSED[:]
rc["ros_bag --ckpt"] = ros_bag.main(["--ckpt", {str(tmp_path)!r}, "--demo-frames", "1",
                                     "--demo-bag", {str(tmp_path / 'camera2')!r}])
print(json.dumps({{"rc": rc, "refused": refused, "ckpt_refused": sorted(set(REFUSED)),
                   "no_realsense": no_realsense}}))
"""
    run = run_without_jax(code, timeout=300, hidden=HIDDEN + TORCH)
    assert run.returncode == 0, run.stderr
    result = json.loads(run.stdout.splitlines()[-1])
    assert result["refused"] == [], f"the robot side tried to import {result['refused']}"
    jax_stack = ("jax", "jaxlib", "flax", "optax", "orbax")  # whichever of them the model code imports first
    assert any(name.partition(".")[0] in jax_stack for name in result["ckpt_refused"]), result
    assert result["rc"].pop("ros_bag --ckpt") == 2
    assert set(result["rc"].values()) == {0}, run.stdout + run.stderr
    said = "--ckpt " + str(tmp_path) + " runs the JAX model, and this install has no "
    assert any(said + name in run.stderr for name in result["ckpt_refused"]), run.stderr
    assert "pip install 'jaxgrasp[train]'" in run.stderr
    assert "ros_bag: 1 frames" in run.stdout and (tmp_path / "predict" / "depth.grasps.json").is_file()
    assert pathlib.Path(tmp_path / "grasps" / "metadata.yaml").is_file()
    if result["no_realsense"] is not None:
        absent(f"pyrealsense2 does not import ({result['no_realsense']}; libusb missing?): `live` not run")
    assert set(result["rc"]) == {"predict", "ros_bag", "live"}
    assert any((tmp_path / "live").iterdir())
