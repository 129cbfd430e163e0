"""docs/own-objects.md end to end on synthetic frames: capture (jaxgrasp.capture, as train.live / train.ros_bag
--save write), label through the labeller's HTTP interface with the true rectangles and object ids (no browser),
then train.finetune --dataset cornell on the folder as it is, with the per-object metrics of the labelled ids."""

import json

import numpy as np
import pytest

pytest.importorskip("flask")

from jaxgrasp.camera_grasps import CameraFrame  # noqa: E402
from jaxgrasp.capture import CaptureWriter  # noqa: E402
from jaxgrasp.data.cornell import CornellReader  # noqa: E402
from jaxgrasp.data.synthetic import generate_sample  # noqa: E402
from jaxgrasp.grasp import Grasp  # noqa: E402
from jaxgrasp.label.server import create_app  # noqa: E402
from jaxgrasp.label.store import FrameStore  # noqa: E402
from jaxgrasp.robot import REALSENSE_D435_640X480  # noqa: E402

FRAMES = 10
SKIPPED = 9  # one frame the user skips: it must not become a sample


@pytest.fixture(scope="module")
def labelled(tmp_path_factory):
    folder = tmp_path_factory.mktemp("own") / "my_objects"
    writer = CaptureWriter(folder, every=1)
    scenes = [generate_sample(seed, 0, multi=True) for seed in range(FRAMES)]
    for scene in scenes:
        depth_mm = np.round(np.nan_to_num(scene.depth) * 1000).astype(np.uint16)  # a camera's z16 frame
        writer.offer(CameraFrame(depth=depth_mm, depth_scale=0.001, rgb=scene.rgb, intrinsics=REALSENSE_D435_640X480))
    client = create_app(FrameStore(folder), None).test_client()
    for k, scene in enumerate(scenes):
        name = f"pcd{k:04d}"
        frame = client.get(f"/api/frames/{name}").get_json()
        assert (frame["width"], frame["height"], frame["version"]) == (640, 480, 0)
        if k == SKIPPED:
            body = {"version": 0, "skipped": True}
        else:
            grasps = [dict(x=g.x, y=g.y, angle=g.angle, width=g.width, length=g.length, object_id=int(i))
                      for g, i in zip((Grasp.from_rectangle(r) for r in scene.rectangles), scene.object_ids)]
            body = {"version": 0, "grasps": grasps}
        r = client.put(f"/api/frames/{name}", data=json.dumps(body), content_type="application/json")
        assert r.status_code == 200, r.get_json()
    return folder, scenes


def test_the_labelled_folder_reads_back_as_the_truth(labelled):
    folder, scenes = labelled
    reader = CornellReader(folder)
    assert reader.names == [f"pcd{k:04d}" for k in range(FRAMES) if k != SKIPPED]
    for k, name in enumerate(reader.names):
        sample, scene = reader.load(k), scenes[int(name[3:])]
        np.testing.assert_allclose(sample.rectangles, scene.rectangles, atol=1e-9)  # corners -> grasp -> corners
        np.testing.assert_array_equal(sample.object_ids, scene.object_ids)
        assert sample.rgb.shape == (480, 640, 3)
        np.testing.assert_allclose(sample.depth, np.round(np.nan_to_num(scene.depth) * 1000) / 1000, atol=2e-3)


def test_finetune_trains_on_the_labelled_folder_as_it_is(labelled, tmp_path):
    from jax import device_get

    from jaxgrasp import models
    from jaxgrasp.checkpoint import save_variables
    from train import finetune

    folder, _ = labelled
    init = tmp_path / "pre.ckpt"  # stands in for pretrained:NAME (tests/test_pretrained.py runs that path)
    model = models.build("squeezenet")
    save_variables(init, device_get(models.random_variables(model, 11)), models.describe(model))
    out = tmp_path / "out"
    # The flags of tests/test_finetune.py's command run, so that the compiled step comes from the XLA cache.
    result, metrics = finetune.main([
        "--init", str(init), "--dataset", "cornell", "--dataset-path", str(folder), "--input-size", "64",
        "--crop-size", "200", "--batch-size", "4", "--epochs", "1", "--batches-per-epoch", "2", "--val-batches", "1",
        "--top-k", "5", "--lr", "3e-3", "--lr-schedule", "constant", "--freeze", "stem", "fire[2-8]",
        "--unfreeze-after", "1", "--no-progress", "--outdir", str(out)])
    split = json.loads((out / "multi.logs" / "split.json").read_text())["splits"]
    reader = CornellReader(folder)
    assert sorted(split["train"] + split["val"]) == sorted(reader.names)  # 7:3 of the 9 labelled frames
    assert len(split["val"]) == 3
    assert metrics["split"] == "val" and np.isfinite(metrics["val_loss"])
    objects = sum(len(set(reader.load(reader.names.index(n)).object_ids)) for n in split["val"])
    # per object (these keys exist only when the samples carry object ids): the objects inside the crop
    assert 3 <= metrics["val_objects"] <= objects and 0 <= metrics["val_object_accuracy"] <= 1
    assert result.ckpt_dir.is_dir() and (out / "multi.logs" / "predictions.png").is_file()
