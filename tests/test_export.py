"""jaxgrasp.export, jaxgrasp.export_runtime and train.export: each format round-trips through its parity check,
a broken export writes nothing, the sidecar records the training input spec, and the documented torch snippet
loads the export."""

import json
import pathlib
import re
import shutil
import sys

import jax
import numpy as np
import pytest

torch = pytest.importorskip("torch", exc_type=ImportError)  # also a torch that is broken

from jaxgrasp import export, export_runtime, models  # noqa: E402
from jaxgrasp.checkpoint import save_variables  # noqa: E402
from jaxgrasp.frames import InputSpec, input_spec_from_config  # noqa: E402
from jaxgrasp.torch.networks import from_config, mirror, mirror_fields  # noqa: E402

torch.set_num_threads(2)
from tiny_nets import NETWORK, tiny_variables  # noqa: E402

CONFIG = {"use_depth": True, "use_rgb": False, "input_size": 64, "crop_size": 200, "crop": "centre",
          "network": "squeezenet"}




@pytest.fixture(scope="module")
def tiny_ckpt(tmp_path_factory) -> pathlib.Path:
    directory = tmp_path_factory.mktemp("export") / "tiny.ckpt"
    save_variables(directory, tiny_variables(), NETWORK, config=CONFIG)
    return directory


@pytest.fixture(scope="module")
def torch_export(tiny_ckpt) -> export.ExportResult:
    """The default export of the tiny checkpoint (torch, safetensors, next to it)."""
    return export.export_checkpoint(tiny_ckpt)


@pytest.fixture(scope="module")
def onnx_export(tiny_ckpt) -> export.ExportResult:
    """The default ONNX export of the tiny checkpoint (next to it), run through onnxruntime in its parity check."""
    pytest.importorskip("onnxruntime", reason="onnxruntime not installed (pip install 'jaxgrasp[onnx]')")
    return export.export_checkpoint(tiny_ckpt, "onnx")


def _jax_maps(x):
    return {k: np.asarray(v) for k, v in export.jax_forward(NETWORK)(tiny_variables(), x).items()}


@pytest.mark.filterwarnings("ignore:`torch.jit.load` is deprecated:DeprecationWarning")
@pytest.mark.parametrize("fmt, name", [("torch", None), ("torch", "weights.pt"), ("torchscript", None),
                                       ("onnx", None)])
def test_each_format_round_trips_with_parity(tiny_ckpt, torch_export, tmp_path, fmt, name, request):
    out = tmp_path / name if name else None
    if fmt == "onnx":  # the module's export (skips without onnxruntime), also used by the batch test
        result = request.getfixturevalue("onnx_export")
    else:
        result = torch_export if (fmt, name) == ("torch", None) else export.export_checkpoint(tiny_ckpt, fmt, out)
    assert result.max_abs_diff < 1e-4
    assert result.checked == f"the written {fmt} file"
    expected = out or tiny_ckpt.parent / ("tiny" + export_runtime.SUFFIXES[fmt])  # default: next to the checkpoint
    assert result.path == expected and expected.is_file()
    sidecar = json.loads(export_runtime.sidecar_path(expected).read_text())
    assert sidecar["input"] == InputSpec(("depth",), 64, 200, "centre").to_dict()
    assert sidecar["input_source"] == "checkpoint config"
    assert sidecar["parity"]["max_abs_diff"] == result.max_abs_diff
    assert sidecar["weights"] == ("pt" if name else "safetensors" if fmt == "torch" else fmt)
    # the written file, loaded again, reproduces the JAX model on another input
    x = export.sample_input(result.input_spec, seed=7)
    got, ref = export_runtime.load_export(expected).predict(x), _jax_maps(x)
    assert set(got) == set(ref) == {"quality", "cos", "sin", "width"}
    assert max(float(np.max(np.abs(got[k] - ref[k]))) for k in ref) < 1e-4
    if fmt == "torchscript":  # torch.jit.load alone runs it, without the sidecar (the file embeds a copy)
        export_runtime.sidecar_path(expected).unlink()
        with torch.no_grad():
            quality = torch.jit.load(str(expected)).eval()(torch.from_numpy(x.transpose(0, 3, 1, 2)))[0]
        assert float(np.max(np.abs(quality.numpy().transpose(0, 2, 3, 1) - ref["quality"]))) < 1e-4
        assert export_runtime.load_export(expected).sidecar["input"]["crop_size"] == 200


def test_broken_export_fails_parity_and_writes_nothing(tiny_ckpt, torch_export, tmp_path, monkeypatch):
    old = tmp_path / "old.safetensors"  # an earlier good export at the path the broken one aims for
    shutil.copy(torch_export.path, old)
    shutil.copy(torch_export.sidecar, export_runtime.sidecar_path(old))
    before = old.read_bytes(), export_runtime.sidecar_path(old).read_text()
    honest = export.torch_mirror

    def corrupted(network, variables):
        net = honest(network, variables)
        with torch.no_grad():
            net.pos_output.bias += 0.5  # one corrupted weight
        return net

    monkeypatch.setattr(export, "torch_mirror", corrupted)
    for fmt, out in (("torch", tmp_path / "new.safetensors"), ("torch", old)):
        with pytest.raises(export.ParityError, match=r"parity check failed, nothing written: max \|export - JAX\| "
                                                     r"= 0\.5 on output 'quality'"):
            export.export_checkpoint(tiny_ckpt, fmt, out)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["old.safetensors", "old.safetensors.json"]  # no temps
    assert (old.read_bytes(), export_runtime.sidecar_path(old).read_text()) == before  # the earlier export is untouched


def test_onnx_export_runs_a_batch_of_frames_row_by_row_as_one_frame_each(onnx_export):
    """The exported graph's batch axis is dynamic: 3 different frames in one call give each frame's own maps."""
    import onnxruntime

    session = onnxruntime.InferenceSession(str(onnx_export.path), providers=["CPUExecutionProvider"])
    assert [i.shape[0] for i in session.get_inputs() + session.get_outputs()] == ["batch"] * 5
    model = export_runtime.load_export(onnx_export.path)
    frames = np.concatenate([export.sample_input(onnx_export.input_spec, seed=s) for s in (1, 2, 3)])
    batch = model.predict(frames)
    assert {k: v.shape for k, v in batch.items()} == {k: (3, 64, 64, 1) for k in ("quality", "cos", "sin", "width")}
    for row in range(3):
        one = model.predict(frames[row:row + 1])
        for key in one:
            np.testing.assert_allclose(batch[key][row], one[key][0], rtol=1e-5, atol=1e-5, err_msg=key)
    assert np.max(np.abs(batch["quality"][0] - batch["quality"][1])) > 1e-3  # the rows differ: different frames


def _bad_sidecars(good: bytes) -> dict:
    version = json.loads(good)
    version["jaxgrasp_export"] = 2
    spec = json.loads(good)
    spec["input"]["channels"] = ["infrared"]
    return {"not JSON": b"this is not JSON\n", "truncated": good[: len(good) // 2], "binary": b"\x80\xff\x00\x13PK",
            "not an object": b"[1, 2, 3]", "wrong version": json.dumps(version).encode(),
            "bad input spec": json.dumps(spec).encode()}


BAD_SIDECAR_ERRORS = {
    "missing": r"no sidecar tiny\.safetensors\.json beside it; it records the network and the input spec",
    "not JSON": r"export sidecar is not readable JSON, it may be truncated or corrupt",
    "truncated": r"export sidecar is not readable JSON, it may be truncated or corrupt",
    "binary": r"export sidecar is not readable JSON, it may be truncated or corrupt",
    "not an object": r"export sidecar must be a JSON object, got list",
    "wrong version": r"export sidecar version 2, but this jaxgrasp reads version 1; write the export again",
    "bad input spec": r"the sidecar's input spec .* is not one: input channels must be some of",
}


@pytest.mark.parametrize("case", BAD_SIDECAR_ERRORS)
def test_a_bad_sidecar_is_one_clear_error_naming_the_file(torch_export, tmp_path, case):
    """load_export and GraspDetector.from_export: an ExportError naming the file and what is wrong, not a
    KeyError, AttributeError or JSONDecodeError from deep inside."""
    from jaxgrasp.detect import GraspDetector

    weights = shutil.copy(torch_export.path, tmp_path / "tiny.safetensors")
    side = export_runtime.sidecar_path(weights)
    if case != "missing":
        side.write_bytes(_bad_sidecars(torch_export.sidecar.read_bytes())[case])
    named = re.escape(str(weights if case == "missing" else side)) + ": "
    for load in (export_runtime.load_export, GraspDetector.from_export):
        with pytest.raises(export_runtime.ExportError, match=named + BAD_SIDECAR_ERRORS[case]):
            load(weights)


def test_a_corrupt_sidecar_inside_a_torchscript_file_is_named_not_called_missing(tmp_path):
    """A TorchScript export whose embedded sidecar is not JSON: one ExportError naming the file and the
    embedded copy (it used to read as 'no sidecar')."""
    torch = pytest.importorskip("torch")
    path = tmp_path / "bad.pt"
    torch.jit.save(torch.jit.script(torch.nn.Identity()), str(path),
                   _extra_files={export_runtime.TORCHSCRIPT_EXTRA: b"{not json"})
    with pytest.raises(export_runtime.ExportError, match=re.escape(f"{path}: the sidecar embedded in this "
                                                                   "TorchScript file") + ".* is not readable JSON"):
        export_runtime.read_sidecar(path)


def test_input_spec_defaults_are_the_training_defaults():
    """frames takes its fallback defaults from InputSpec, not from the training config it must not import."""
    import dataclasses

    from jaxgrasp.training.config import TrainConfig

    assert input_spec_from_config(dataclasses.asdict(TrainConfig()))[0] == InputSpec()


def test_a_recorded_input_spec_comes_before_the_config():
    from jaxgrasp.frames import checkpoint_input_spec

    recorded = InputSpec(("depth", "rgb"), 96, 250, "label-centre")
    assert checkpoint_input_spec(recorded.to_dict(), CONFIG) == (recorded, "checkpoint input spec")
    assert checkpoint_input_spec(None, CONFIG) == input_spec_from_config(CONFIG)


def test_input_spec_defaults_when_the_checkpoint_stores_no_config():
    spec, note = input_spec_from_config(None)  # an import_torch checkpoint
    assert spec == InputSpec(("depth",), 128, 300, "centre") and "TrainConfig defaults" in note
    spec, note = input_spec_from_config({"use_rgb": True, "input_size": 96, "crop_size": 250})
    assert spec.channels == ("depth", "rgb") and spec.in_channels == 4
    assert (spec.input_size, spec.crop_size) == (96, 250)
    assert note == "checkpoint config (TrainConfig defaults for use_depth, crop)"


def test_rgb_checkpoint_with_a_depth_config_is_refused(tmp_path):
    rgb = {"name": "squeezenet", "options": {"in_channels": 3}}
    directory = tmp_path / "rgb.ckpt"
    save_variables(directory, jax.device_get(models.random_variables(models.build_network(rgb), 0)), rgb,
                   config=CONFIG)
    with pytest.raises(export_runtime.ExportError, match="takes 3 input channel.*depth"):
        export.export_checkpoint(directory, "torch")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rgb.ckpt"]


def test_mirror_from_plain_fields_matches_the_linen_spec():
    spec = {"name": "cbam-aspp-squeezenet", "options": {"head": "classification", "in_channels": 4,
                                                        "aspp_placement": "fire9", "aspp_rates": [1, 2]}}
    fields = json.loads(json.dumps(mirror_fields(spec)))  # through JSON, as the sidecar stores it
    a, b = from_config(fields), mirror(spec)
    assert type(a) is type(b)
    assert {k: tuple(v.shape) for k, v in a.state_dict().items()} == {k: tuple(v.shape) for k, v in
                                                                      b.state_dict().items()}
    with pytest.raises(ValueError, match="unknown field"):
        from_config({"in_channels": 1, "bogus": 2})


def test_documented_torch_snippet_loads_the_export(torch_export):
    """The three printed lines rebuild the net (tests/test_detect.py runs them in a process without JAX)."""
    result = torch_export
    assert len(result.snippet.splitlines()) == 3
    scope: dict = {}
    exec(result.snippet, scope)
    x = export.sample_input(result.input_spec, seed=2)
    with torch.no_grad():
        quality = scope["net"](torch.from_numpy(x.transpose(0, 3, 1, 2)))[0].numpy().transpose(0, 2, 3, 1)
    assert float(np.max(np.abs(quality - _jax_maps(x)["quality"]))) < 1e-4


def test_cli_exports_and_prints_the_parity(tiny_ckpt, tmp_path, capsys):
    from train.export import main

    assert main(["--ckpt", str(tiny_ckpt), "--out", str(tmp_path / "cli.safetensors")]) == 0
    text = capsys.readouterr().out
    assert "parity: max |export - JAX| = " in text and "input depth, a 200-px square" in text
    assert "from_config" in text and (tmp_path / "cli.safetensors.json").is_file()


def test_cli_without_a_checkpoint_says_how_to_make_one(tmp_path, monkeypatch, capsys):
    from train.export import main

    monkeypatch.chdir(tmp_path)
    assert main([]) == 2  # the default checkpoints/cornell.ckpt does not exist here
    err = capsys.readouterr().err
    assert "checkpoints/cornell.ckpt: no such checkpoint directory" in err and "python -m train.pretrain" in err
    assert list(tmp_path.iterdir()) == []


def test_onnx_without_onnxruntime_checks_the_exported_module_and_says_so(tiny_ckpt, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "onnxruntime", None)  # import onnxruntime -> ImportError
    result = export.export_checkpoint(tiny_ckpt, "onnx", tmp_path / "net.onnx")
    assert result.max_abs_diff < 1e-4 and "onnxruntime is not installed" in result.checked
    assert json.loads(result.sidecar.read_text())["parity"]["checked"] == result.checked
    with pytest.raises(export_runtime.ExportError, match=r"needs onnxruntime: pip install 'jaxgrasp\[onnx\]'"):
        export_runtime.load_export(result.path)
