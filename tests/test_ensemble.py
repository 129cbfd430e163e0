"""Ensembles (issue 29): several seeds of one network run as one network, through every path a network takes.

The rule is the probabilities' mean (quality, width, cos, sin by their mean; the angle classes by their mean
softmax); the fold, the torch mirror, the ONNX export and the detector give the ensemble's maps, and
`train.ensemble` joins checkpoints into one that evaluation and prediction read like any other.
"""

import json

import jax
import numpy as np
import pytest

from jaxgrasp import models
from jaxgrasp.checkpoint import read_checkpoint, save_variables
from jaxgrasp.models.ensemble import GraspEnsemble

ASPP_NET = {"name": "cbam-aspp-squeezenet", "options": {"in_channels": 3, "head": "classification",
                                                        "head_features": 8}}
CLASS_NET = {"name": "squeezenet", "options": {"in_channels": 3, "head": "classification", "head_features": 8}}
SPEC = {"channels": ["rgb"], "input_size": 64, "crop_size": 96, "crop": "centre"}


def _member_variables(model, seeds):
    return [jax.device_get(models.random_variables(model, s)) for s in seeds]


def _input(size=64, channels=3, seed=0):
    return np.random.default_rng(seed).uniform(-1, 1, (1, size, size, channels)).astype(np.float32)


@pytest.mark.parametrize("head", ["classification", "regression"])
def test_an_ensemble_gives_the_mean_of_its_members_probabilities(head):
    single = models.build("cbam-squeezenet", 3, head=head, head_features=8)
    ensemble = models.build("cbam-squeezenet", 3, head=head, head_features=8, members=3)
    assert isinstance(ensemble, GraspEnsemble) and "members" not in models.describe(single)["options"]
    assert models.describe(ensemble)["options"]["members"] == 3
    assert models.build_network(models.describe(ensemble)) == ensemble
    members = _member_variables(single, (1, 2, 3))
    variables = models.stack_members(members)
    assert sorted(variables["params"]) == ["members_0", "members_1", "members_2"]
    x = _input()
    got = ensemble.apply(variables, x)
    outs = [single.apply(v, x) for v in members]
    assert set(got) == set(outs[0])
    for key in got:
        if key == "angle_logits":  # its softmax is the mean softmax, so the grasp probability is the mean's
            want = np.mean([jax.nn.softmax(o[key], -1) for o in outs], 0)
            np.testing.assert_allclose(jax.nn.softmax(got[key], -1), want, atol=1e-6)
        else:
            np.testing.assert_allclose(got[key], np.mean([o[key] for o in outs], 0), atol=1e-6)
    # the members differ, so a wrong rule (one member, a sum) would show
    assert np.abs(outs[0]["quality"] - outs[1]["quality"]).max() > 1e-2


def test_stacking_refuses_one_member_or_members_of_two_networks():
    a = models.random_variables(models.build("squeezenet", 1), 0)
    b = models.random_variables(models.build("squeezenet", 1, head_features=8), 0)
    with pytest.raises(ValueError, match="at least 2 members"):
        models.stack_members([a])
    with pytest.raises(ValueError, match="member 1's variables differ"):
        models.stack_members([a, b])
    with pytest.raises(ValueError, match="members must be a positive integer"):
        models.build("squeezenet", 1, members=0)


def test_folded_and_torch_mirrored_ensembles_give_its_maps():
    from jaxgrasp.torch import GraspEnsembleTorch, from_config, jax_to_torch, mirror_fields, run_torch, torch_to_jax

    ensemble = models.build_network({**ASPP_NET, "options": {**ASPP_NET["options"], "members": 2}})
    variables = models.stack_members(_member_variables(models.build_network(ASPP_NET), (4, 5)))
    x = _input()
    want = ensemble.apply(variables, x)
    folded_model, folded = models.fold_batchnorm(ensemble, variables)
    got = folded_model.apply(folded, x)
    for key in want:
        np.testing.assert_allclose(got[key], want[key], atol=1e-4)
    fields = mirror_fields(ensemble)
    assert fields["members"] == 2 and "members" not in mirror_fields(models.build_network(ASPP_NET))
    net = from_config(json.loads(json.dumps({"mirror": fields})))  # as a sidecar stores it, no JAX needed
    assert isinstance(net, GraspEnsembleTorch)
    state = jax_to_torch(variables, ensemble)
    assert "members.1.stem.0.weight" in state and "members.0.aspp.atrous.2.0.weight" in state
    net.load_state_dict(state, strict=True)
    torch_maps = run_torch(net, x)
    for key in want:
        np.testing.assert_allclose(torch_maps[key], want[key], atol=1e-4)
    back = torch_to_jax(state, ensemble)
    assert all(np.array_equal(a, b) for a, b in zip(jax.tree.leaves(back), jax.tree.leaves(variables)))


@pytest.fixture(scope="module")
def member_checkpoints(tmp_path_factory):
    root = tmp_path_factory.mktemp("members")
    model = models.build_network(CLASS_NET)
    paths = []
    for seed in (7, 8, 9):
        path = root / f"seed{seed}.ckpt"
        variables = _member_variables(model, (seed,))[0]
        width = variables["params"]["width_output"]  # a positive opening, so the detector keeps its grasps
        width["kernel"], width["bias"] = width["kernel"] * 0.05, np.full((1,), 0.2, np.float32)
        save_variables(path, variables, models.describe(model),
                       config={"network": "squeezenet", "seed": seed}, input=SPEC)
        paths.append(path)
    return paths


def test_the_command_joins_checkpoints_into_one_that_reads_like_any_other(member_checkpoints, tmp_path, capsys):
    from jaxgrasp.commands import ensemble as command

    out = tmp_path / "ens.ckpt"
    assert command.main([*map(str, member_checkpoints[:2]), "--out", str(out)]) == 0
    said = capsys.readouterr().out
    assert f"wrote {out}: squeezenet x2" in said and "train.evaluate --ckpt" in said
    joined = read_checkpoint(out)
    assert joined.network["options"]["members"] == 2 and joined.input == SPEC
    assert [m["checkpoint"] for m in joined.config["ensemble_of"]] == [str(p) for p in member_checkpoints[:2]]
    members = [read_checkpoint(p).variables for p in member_checkpoints[:2]]
    x = _input(seed=3)
    want = models.build_network(joined.network).apply(models.stack_members(members), x)
    got = models.build_network(joined.network).apply(joined.variables, x)
    for key in want:
        np.testing.assert_array_equal(got[key], want[key])
    # an ensemble joined with one more checkpoint contributes its own members: three, in order
    bigger = tmp_path / "ens3.ckpt"
    assert command.main([str(out), str(member_checkpoints[2]), "--out", str(bigger)]) == 0
    three = read_checkpoint(bigger)
    assert three.network["options"]["members"] == 3
    np.testing.assert_array_equal(three.variables["params"]["members_2"]["stem"]["conv"]["kernel"],
                                  read_checkpoint(member_checkpoints[2]).variables["params"]["stem"]["conv"]["kernel"])
    # an existing --out is kept unless --overwrite
    assert command.main([*map(str, member_checkpoints[:2]), "--out", str(out)]) == 2
    assert "already exists" in capsys.readouterr().err
    assert command.main([*map(str, member_checkpoints[1:]), "--out", str(out), "--overwrite"]) == 0
    assert [m["checkpoint"] for m in read_checkpoint(out).config["ensemble_of"]] == \
        [str(p) for p in member_checkpoints[1:]]


def test_the_command_refuses_members_of_another_network_or_input(member_checkpoints, tmp_path, capsys):
    from jaxgrasp.commands import ensemble as command

    other = tmp_path / "other.ckpt"
    model = models.build("squeezenet", 3, head="classification", head_features=16)
    save_variables(other, models.random_variables(model, 0), models.describe(model), input=SPEC)
    assert command.main([str(member_checkpoints[0]), str(other), "--out", str(tmp_path / "x.ckpt")]) == 2
    err = capsys.readouterr().err
    assert f"ensemble: error: {other}: network" in err and "one network with one configuration" in err
    moved = tmp_path / "moved.ckpt"
    model = models.build_network(CLASS_NET)
    save_variables(moved, models.random_variables(model, 1), models.describe(model), input={**SPEC, "crop_size": 128})
    assert command.main([str(member_checkpoints[0]), str(moved), "--out", str(tmp_path / "y.ckpt")]) == 2
    assert f"{moved}: input spec" in capsys.readouterr().err
    assert not (tmp_path / "x.ckpt").exists() and not (tmp_path / "y.ckpt").exists()
    with pytest.raises(SystemExit):
        command.main([str(member_checkpoints[0])])
    assert "give two or more checkpoints" in capsys.readouterr().err


def test_an_ensemble_exports_as_one_onnx_file_the_detector_runs_like_its_checkpoint(member_checkpoints, tmp_path):
    pytest.importorskip("onnxruntime")
    from jaxgrasp.detect import GraspDetector
    from jaxgrasp.ensemble import join_checkpoints
    from jaxgrasp.export import export_checkpoint

    ckpt = join_checkpoints(member_checkpoints[:2], tmp_path / "ens.ckpt").out
    result = export_checkpoint(ckpt, "onnx", tmp_path / "ens.onnx")
    sidecar = json.loads(result.sidecar.read_text())
    assert sidecar["network"]["options"]["members"] == 2 and sidecar["mirror"]["members"] == 2
    assert sidecar["parity"]["checked"] == "the written onnx file" and sidecar["parity"]["max_abs_diff"] < 1e-4
    frame = np.random.default_rng(1).uniform(0, 255, (96, 96, 3)).astype(np.uint8)
    settings = {"threshold": 0.0, "min_distance": 4}  # random members: peaks closer than the 13 px default
    by_jax = GraspDetector.from_checkpoint(ckpt, **settings).detect(rgb=frame)
    by_onnx = GraspDetector.from_export(result.path, **settings).detect(rgb=frame)
    assert by_jax and len(by_jax) == len(by_onnx)
    assert [v for g in by_jax for v in (g.x, g.y)] == pytest.approx([v for g in by_onnx for v in (g.x, g.y)], abs=0.5)


def test_the_shipped_ensemble_is_the_one_its_run_measured():
    """The registry's figures are those benchmarks.ensemble_real read once on test, for these members."""
    import pathlib

    from jaxgrasp import pretrained

    entry = pretrained.get("cbam-aspp-squeezenet-x3-cornell-rgb")
    root = pathlib.Path(__file__).resolve().parents[1]
    run = json.loads((root / "docs/results/real/ensemble/result.json").read_text())
    assert entry.network["options"]["members"] == len(run["members"]) == entry.accuracy["members"] == 3
    test = run["test"]
    assert entry.accuracy["test_top1"] == pytest.approx(test["ensemble_plain"]["accuracy"], abs=5e-4)
    assert entry.accuracy["test_top1_flip_average"] == pytest.approx(test["ensemble_flip_average"]["accuracy"],
                                                                     abs=5e-4)
    assert entry.accuracy["member_test_top1"] == pytest.approx(
        [test[f"seed{m['seed']}"]["accuracy"] for m in run["members"]], abs=5e-4)
    assert entry.accuracy["val_top1"] == pytest.approx(run["val"]["plain"]["accuracy"], abs=5e-4)
    assert test["ensemble_plain"]["accuracy"] > max(test[f"seed{m['seed']}"]["accuracy"] for m in run["members"])
    # its interval: the photographs of the split's test part drawn again (scored in the reader's sorted order)
    from jaxgrasp.data.crops import source_id
    from jaxgrasp.training.intervals import bootstrap_interval

    split = json.loads((root / "docs/results/real/ensemble/split.json").read_text())
    photographs = [source_id(name) for name in sorted(split["splits"]["test"])]
    assert entry.accuracy["test_top1_interval_95"] == pytest.approx(
        bootstrap_interval(test["ensemble_plain"]["per_image_top1"], photographs), abs=5e-4)
