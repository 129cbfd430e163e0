"""The ONNX exports shipped beside the weights (jaxgrasp.pretrained, issue 30): sha256-checked with their
sidecars, rebuilt from the JAX weights and compared with the shipped files by their outputs, and run by name
on a robot PC without JAX (the runtime picked and said)."""

import json
import shutil

import numpy as np
import pytest
from robot_fixtures import camera_frames

from jaxgrasp import pretrained
from without_jax import HIDDEN, TORCH, run_without_jax

NAMES = pretrained.names()


@pytest.mark.parametrize("name", NAMES)
def test_each_model_ships_an_onnx_export_that_holds_its_sha256s(name):
    entry = pretrained.get(name).export("onnxruntime")
    assert entry is not None and entry.path.stat().st_size < 4 << 20  # small: package data
    assert pretrained.verified_export(name) == entry.path
    sidecar = json.loads(entry.sidecar.read_text())
    assert sidecar["checkpoint"] == pretrained.reference(name) and sidecar["input"] == {
        **pretrained.get(name).input, "normalisation": "ggcnn", "depth_units": "metres"}
    assert sidecar["shipped"]["weights_sha256"] == pretrained.get(name).sha256  # made from the shipped weights


def test_a_damaged_or_missing_export_or_sidecar_is_refused(tmp_path, monkeypatch):
    name = "squeezenet-cornell-depth"
    entry = pretrained.get(name).export("onnxruntime")
    copy = tmp_path / "pretrained"
    copy.mkdir()
    for path in (entry.path, entry.sidecar):
        shutil.copy(path, copy)
    monkeypatch.setattr(pretrained, "HERE", copy)
    assert pretrained.verified_export(name) == copy / entry.file
    side = json.loads((copy / (entry.file + ".json")).read_text())
    side["input"]["crop_size"] = 200  # a sidecar edited by hand: a model run on the wrong crop
    (copy / (entry.file + ".json")).write_text(json.dumps(side))
    with pytest.raises(pretrained.PretrainedError, match=r"\.onnx\.json: sha256 .* damaged or was replaced"):
        pretrained.verified_export(name)
    (copy / entry.file).unlink()
    with pytest.raises(pretrained.PretrainedError, match="onnxruntime export .* missing from the install"):
        pretrained.verified_export(name)
    with pytest.raises(pretrained.PretrainedError, match="ships no onnxruntime-int8 export .*ships: onnxruntime"):
        pretrained.verified_export(name, "onnxruntime-int8")


def test_auto_takes_the_fastest_runtime_installed_and_says_when_there_is_none(monkeypatch):
    name = "cbam-aspp-squeezenet-cornell-rgb"
    assert pretrained.pick_runtime(name) == pretrained.FASTEST_FIRST[0] == "jax"  # as measured (docs/runtimes.md)
    monkeypatch.setattr(pretrained, "installed", lambda runtime: runtime != "jax")  # a robot install
    assert pretrained.pick_runtime(name) == "onnxruntime"
    with pytest.raises(pretrained.PretrainedError, match=r"jax is not installed: pip install 'jaxgrasp\[train\]'"):
        pretrained.pick_runtime(name, "jax")
    monkeypatch.setattr(pretrained, "installed", lambda runtime: False)
    with pytest.raises(pretrained.PretrainedError, match="needs onnxruntime .* or JAX"):
        pretrained.pick_runtime(name)


@pytest.mark.slow
@pytest.mark.parametrize("name", NAMES)
def test_the_shipped_export_is_what_the_weights_export_to(name, tmp_path, monkeypatch):
    """Rebuilt from the shipped weights (jaxgrasp.pretrained.build, parity-checked against JAX as it writes),
    the export gives the shipped file's outputs, and both give the JAX model's."""
    pytest.importorskip("onnxruntime")
    monkeypatch.setenv("JAXGRASP_CACHE", str(tmp_path / "cache"))
    from jaxgrasp.export import jax_forward, sample_input
    from jaxgrasp.export_runtime import load_export
    from jaxgrasp.frames import InputSpec
    from jaxgrasp.pretrained.build import export_float

    rebuilt = load_export(export_float(name, tmp_path))
    shipped = load_export(pretrained.verified_export(name))
    assert {k: v for k, v in rebuilt.sidecar.items() if k != "parity"} == {
        k: v for k, v in shipped.sidecar.items() if k != "parity"}
    model, variables = pretrained.load_variables(name)
    x = np.concatenate([sample_input(InputSpec.from_dict(model.input), seed) for seed in (1, 2)])
    reference = jax_forward(model.network)(variables, x)
    got_rebuilt, got_shipped = rebuilt.predict(x), shipped.predict(x)
    for key, ref in reference.items():
        scale = float(np.abs(np.asarray(ref)).max())
        np.testing.assert_allclose(got_shipped[key], got_rebuilt[key], atol=1e-5 * max(scale, 1), err_msg=key)
        np.testing.assert_allclose(got_shipped[key], np.asarray(ref), atol=1e-4 * max(scale, 1), err_msg=key)


def test_a_shipped_model_runs_by_name_without_jax_or_torch(tmp_path):
    """The robot PC: onnxruntime only. `--pretrained NAME` runs the shipped export, says it runs on
    onnxruntime, and finds the grasps that the float export's own session finds in the parent."""
    pytest.importorskip("onnxruntime")
    frames, _ = camera_frames(1)
    depth, rgb = frames[0]
    np.save(tmp_path / "depth.npy", depth)
    np.save(tmp_path / "rgb.npy", rgb)
    code = f"""
import json, sys
import numpy as np
from jaxgrasp.detect import GraspDetector, grasps_to_json
out = {{}}
for name in {NAMES!r}:
    d = GraspDetector.pretrained(name)
    out[name] = [d.source, grasps_to_json(d.detect(depth=np.load({str(tmp_path / 'depth.npy')!r}),
                                                   rgb=np.load({str(tmp_path / 'rgb.npy')!r})))]
loaded = sorted({{m.split(".")[0] for m in sys.modules}} & set({HIDDEN + TORCH!r}))
print(json.dumps({{"out": out, "loaded": loaded}}))
"""
    run = run_without_jax(code, hidden=HIDDEN + TORCH, timeout=120)
    assert run.returncode == 0, run.stderr
    result = json.loads(run.stdout.splitlines()[-1])
    assert result["loaded"] == []
    from jaxgrasp.detect import GraspDetector

    for name in NAMES:
        source, grasps = result["out"][name]
        assert source == f"pretrained:{name} on onnxruntime (the fastest runtime installed)"
        here = GraspDetector.from_export(pretrained.verified_export(name)).detect(depth=depth, rgb=rgb)
        assert len(grasps) == len(here) >= 1
        for g, h in zip(grasps, here):
            assert (g["x"], g["y"], g["angle"]) == pytest.approx((h.x, h.y, h.angle), abs=1e-6)


def test_the_int8_export_ships_where_it_keeps_its_accuracy():
    """Only the RGB model has a real validation set to measure int8 on; it lost 0.2 points (budget 0.5)."""
    pytest.importorskip("onnxruntime")
    from jaxgrasp.detect import GraspDetector
    from jaxgrasp.pretrained.build import INT8_BUDGET

    name = "cbam-aspp-squeezenet-cornell-rgb"
    entry = pretrained.get(name).export("onnxruntime-int8")
    assert -entry.accuracy["val_top1_points_vs_float32"] / 100 <= INT8_BUDGET
    assert pretrained.get("squeezenet-cornell-depth").export("onnxruntime-int8") is None
    sidecar = json.loads(entry.sidecar.read_text())
    assert sidecar["quantisation"]["format"] == "QDQ" and sidecar["shipped"]["weights_sha256"] == pretrained.get(
        name).sha256
    frames, _ = camera_frames(1)
    detector = GraspDetector.pretrained(name, runtime="onnxruntime-int8")
    assert detector.source == f"pretrained:{name} on onnxruntime-int8 (as asked)"
    assert detector.detect(depth=frames[0][0], rgb=frames[0][1])  # grasps found
