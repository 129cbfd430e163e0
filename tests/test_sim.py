"""jaxgrasp.sim: the simulated camera agrees with jaxgrasp.robot's pinhole model (depth of a plane, pixel
deprojection), the oracle grasps an object and a grasp beside it fails, runs are deterministic for a seed,
and the benchmark / data-set commands write what they promise. Tests that need pybullet skip without it."""

import dataclasses
import json
import math
import re

import cv2
import numpy as np
import pytest

from jaxgrasp.robot.camera import REALSENSE_D435_640X480
from jaxgrasp.sim import camera as simcam
from jaxgrasp.sim.objects import HOUSEHOLD, NUM_RANDOM_URDFS, object_split, random_urdf
from jaxgrasp.sim.policies import SceneView, mask_grasp


@pytest.fixture(scope="module")
def pb():
    return pytest.importorskip("pybullet")


@pytest.fixture()
def world(pb):
    from jaxgrasp.sim.world import SimWorld

    w = SimWorld()
    yield w
    w.close()


def _flat_box(pb, world, centre, half):
    """A static box (no physics effect on anything else in these tests) with its centre at `centre`."""
    c = world.client
    shape = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, physicsClientId=c)
    visual = pb.createVisualShape(pb.GEOM_BOX, halfExtents=half, physicsClientId=c)
    return pb.createMultiBody(0, shape, visual, basePosition=centre, physicsClientId=c)


# ------------------------------------------------------------------------------------------ camera maths


def test_projection_and_view_put_points_where_the_pinhole_model_does():
    cam = simcam.SimCamera()
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(-0.2, 0.2, 50), rng.uniform(-0.15, 0.15, 50), rng.uniform(0.0, 0.2, 50)])
    clip = (cam.projection @ cam.view @ np.column_stack([pts, np.ones(50)]).T).T
    ndc = clip[:, :3] / clip[:, 3:]
    h, w = cam.shape
    ox, oy = simcam.TINY_RENDERER_SAMPLE_OFFSET
    pixels = np.column_stack([(ndc[:, 0] + 1) * w / 2 - ox, (1 - ndc[:, 1]) * h / 2 - oy])
    expected = np.array([cam.pixel_of(q) for q in pts])
    assert np.abs(pixels - expected).max() < 1e-9
    # depth buffer -> z-depth: the camera looks down from 0.65 m, so z-depth = 0.65 - height
    buffer = (ndc[:, 2] + 1) / 2
    assert np.abs(simcam.linearise_depth(buffer, cam.near, cam.far) - (cam.height - pts[:, 2])).max() < 1e-6
    assert simcam.linearise_depth(1.0, cam.near, cam.far) == pytest.approx(cam.far)
    # the camera looks straight down: its optical axis is the base's -z, the image centre the base origin
    assert np.allclose(cam.T_base_cam[:3, 2], [0, 0, -1]) and np.allclose(cam.pixel_of([0, 0, 0]), [320, 240])
    assert cam.intrinsics == REALSENSE_D435_640X480


def test_gl_list_is_column_major_and_bad_clip_planes_are_refused():
    M = np.arange(16.0).reshape(4, 4)
    assert simcam.gl_list(M)[:4] == [0.0, 4.0, 8.0, 12.0]
    with pytest.raises(ValueError, match="near < far"):
        simcam.projection_matrix(REALSENSE_D435_640X480, 640, 480, 1.0, 0.5)
    with pytest.raises(ValueError, match="between near"):
        simcam.SimCamera(height=3.0)


def test_mask_grasp_closes_across_the_smallest_extent():
    mask = np.zeros((200, 200), np.uint8)
    box = cv2.boxPoints(((100.0, 90.0), (80.0, 30.0), 30.0))  # 80 x 30 px, long side turned by 30 degrees
    cv2.fillPoly(mask, [np.round(box).astype(np.int32)], 1)
    g = mask_grasp(mask.astype(bool))
    assert abs(g.x - 100) < 1.5 and abs(g.y - 90) < 1.5
    assert abs(g.width - 30) < 3
    # closing is perpendicular to the long side (cv2 angle 30 deg clockwise on screen = -30 deg in Grasp terms)
    long_side = np.radians(-30.0)
    diff = abs((g.angle - long_side) % math.pi - math.pi / 2)
    assert diff < np.radians(4)
    assert mask_grasp(np.zeros((10, 10), bool)) is None


def test_finger_clearance_sees_a_neighbour_and_a_too_narrow_grasp():
    """A 40 px box (5 cm tall) on a table at 0.65 m, a second box 20 px to its right; fx 600 px, so at the box
    top (0.60 m) a metre is 1000 px and the 2 cm opening margin puts each finger 10 px beyond the grasp's half
    width, 10 px thick."""
    from jaxgrasp.grasp import Grasp
    from jaxgrasp.sim.policies import FingerClearance

    depth = np.full((200, 300), 0.65)
    depth[80:120, 80:120] = 0.60  # the target, columns 80..119
    check, fx = FingerClearance(), 600.0
    across = Grasp(100, 100, 0.0, 44, 20)  # closing along x, 2 px wider than the box each side
    assert check.margin(depth, across, fx) == pytest.approx(0.05) and check.is_clear(depth, across, fx)
    along = Grasp(100, 100, math.pi / 2, 44, 20)  # closing along y: the same box is symmetric
    assert check.is_clear(depth, along, fx)
    depth[80:120, 150:190] = 0.60  # a neighbour starting 30 px right of the box; the right finger spans 132..142
    assert check.is_clear(depth, across, fx)
    depth[80:120, 138:190] = 0.60  # now it reaches under the finger
    assert check.margin(depth, across, fx) == pytest.approx(0.0) and not check.is_clear(depth, across, fx)
    assert check.is_clear(depth, along, fx)  # closing along y, the fingers land beside the box, not on it
    narrow = Grasp(100, 100, math.pi / 2, 10, 20)  # fingers land on the box's own top
    assert not check.is_clear(depth, narrow, fx)
    assert check.margin(depth, Grasp(5, 100, 0.0, 44, 20), fx) == -math.inf  # a finger off the image


def test_object_split_is_fixed_and_disjoint():
    split = object_split()
    assert len(split["train"]) == 900 and len(split["test"]) == 100
    assert sorted(split["train"] + split["test"]) == list(range(NUM_RANDOM_URDFS))
    assert split["test"][:8] == [13, 16, 19, 50, 61, 87, 115, 125] and sum(split["test"]) == 52439
    assert random_urdf(13).id == 13 and {m.id for m in HOUSEHOLD}.isdisjoint(range(NUM_RANDOM_URDFS))
    with pytest.raises(ValueError, match="0..999"):
        random_urdf(1000)


def test_wilson_interval():
    from jaxgrasp.sim.stats import wilson_interval

    lo, hi = wilson_interval(8, 10)
    assert lo == pytest.approx(0.4902, abs=1e-4) and hi == pytest.approx(0.9433, abs=1e-4)
    assert wilson_interval(0, 10) == (0.0, pytest.approx(0.2775, abs=1e-4))
    assert wilson_interval(10, 10) == (pytest.approx(0.7225, abs=1e-4), 1.0)


# ------------------------------------------------------------------------------------- rendered camera


def test_rendered_depth_of_planes_reads_their_distance(pb, world):
    depth = world.render().depth
    assert depth.shape == (480, 640) and depth.dtype == np.float32
    assert np.abs(depth - 0.65).max() < 1e-3  # the table, 0.65 m below the camera, everywhere
    body = _flat_box(pb, world, (0.0, 0.0, 0.14), (0.1, 0.1, 0.01))  # top face at 0.15 m: 0.50 m away
    obs = world.render()
    inside = obs.seg == body
    assert inside.sum() > 5000
    assert np.abs(obs.depth[inside] - 0.50).max() < 1e-3


def _point_of(camera, x, y, depth):
    """Base-frame point of pixel (x, y) at z-depth `depth`."""
    return (camera.T_base_cam @ np.append(camera.intrinsics.deproject(x, y, depth), 1.0))[:3]


@pytest.mark.parametrize("centre", [(0.0, 0.0, 0.1), (0.05, -0.03, 0.002), (-0.12, 0.08, 0.05), (0.2, 0.15, 0.0)])
def test_a_pixel_deprojects_to_the_point_it_shows(pb, world, centre):
    half = (0.01, 0.015, 0.001)
    top = np.array([centre[0], centre[1], centre[2] + 2 * half[2]])
    body = _flat_box(pb, world, (centre[0], centre[1], centre[2] + half[2]), half)
    obs = world.render()
    ys, xs = np.nonzero(obs.seg == body)
    u, v = xs.mean(), ys.mean()
    assert np.hypot(*(world.camera.pixel_of(top) - (u, v))) < 0.75
    back = _point_of(world.camera, u, v, float(np.median(obs.depth[obs.seg == body])))
    assert np.linalg.norm(back - top) < 1e-3


@pytest.mark.parametrize("frac", [0.2, 0.45, 0.55, 0.8])
def test_renderer_samples_pixels_at_their_centres(pb, world, frac):
    """An edge at column 320 + frac and row 240 + frac: the box beyond it covers column 321 and row 241 on,
    whatever frac (a half-pixel error in the projection would flip at 0.5)."""
    z = 0.6
    e = frac * z / world.camera.intrinsics.fx
    body = _flat_box(pb, world, (e + 0.05, -e - 0.05, 0.025), (0.05, 0.05, 0.025))  # top at 0.05 m: 0.6 m away
    m = world.render().seg == body
    assert np.nonzero(m.any(axis=0))[0].min() == 321
    assert np.nonzero(m.any(axis=1))[0].min() == 241


# ------------------------------------------------------------------------------------------- grasping


@pytest.mark.parametrize("model", [HOUSEHOLD[5], random_urdf(13)], ids=["cube", "random_013"])
def test_oracle_grasp_lifts_the_object_and_one_beside_it_fails(world, model):
    from jaxgrasp.sim.benchmark import grasp_target, place_objects, workspace_box
    from jaxgrasp.sim.policies import OraclePolicy

    rng = np.random.default_rng(1)
    place_objects(world, (model,), 1, rng, 0.03, workspace_box(world.camera, 300))
    (body,) = world.objects
    obs = world.render()
    state = world.save_state()
    g = OraclePolicy().propose(SceneView(obs.depth, obs.rgb, obs.seg, (body,)), rng)
    target, _ = grasp_target(world.camera, g, obs.depth)
    result = world.execute(target)
    assert result.success and result.lifted == body and not result.blocked
    world.restore_state(state)
    assert world.aabb(body)[0][2] < 0.01  # back on the table
    beside = dataclasses.replace(target, position=target.position + np.array([0.0, 0.09, 0.0]))
    result = world.execute(beside)
    assert not result.success and result.lifted is None
    assert world.aabb(body)[1][2] < 0.09  # not lifted


def _outcomes(record):
    return [(t["objects"], [(a["grasp"], a["success"], a["target"]) for a in t["attempts"]]) for t in record["trials"]]


def test_benchmark_is_deterministic_for_a_seed_and_writes_its_record(pb, tmp_path):
    from jaxgrasp.sim.benchmark import BenchmarkConfig, run_benchmark
    from jaxgrasp.sim.policies import RandomPolicy
    from jaxgrasp.sim.stats import wilson_interval

    config = BenchmarkConfig(trials=3, seed=7, pictures=1)
    a = run_benchmark(RandomPolicy(), config, tmp_path / "a")
    b = run_benchmark(RandomPolicy(), config, tmp_path / "b")
    assert _outcomes(a) == _outcomes(b)
    c = run_benchmark(RandomPolicy(), BenchmarkConfig(trials=3, seed=8, pictures=0))
    assert _outcomes(c) != _outcomes(a)
    stored = json.loads((tmp_path / "a" / "benchmark.json").read_text())
    assert stored["object_split"]["test"] == object_split()["test"]
    assert _outcomes(stored) == _outcomes(a)  # the file holds the run's own trials
    # isolated: one attempt per trial, whose outcome is the trial's; the summary counts those
    assert all(len(t["attempts"]) == 1 and t["success"] == t["attempts"][0]["success"] for t in stored["trials"])
    won = sum(t["success"] for t in stored["trials"])
    s = stored["summary"]
    assert (s["trials"], s["attempts"], s["successes"], s["success_rate"]) == (3, 3, won, won / 3)
    assert s["success_ci95"] == pytest.approx(wilson_interval(won, 3))
    assert (tmp_path / "a" / "trial000_attempt0.png").is_file() and stored["pictures"] == [
        str(tmp_path / "a" / "trial000_attempt0.png")]


def test_clutter_trial_with_the_oracle_clears_most_objects(world, monkeypatch):
    """Watched from outside the benchmark's bookkeeping: after each grasp, which objects hang in the air."""
    from jaxgrasp.sim.benchmark import BenchmarkConfig, run_benchmark
    from jaxgrasp.sim.policies import OraclePolicy

    real, seen = world.execute, []

    def watched(target):
        result = real(target)
        seen.append((result, {b: (m.name, world.aabb(b)[0][2]) for b, m in world.objects.items()}))
        return result

    monkeypatch.setattr(world, "execute", watched)
    record = run_benchmark(OraclePolicy(), BenchmarkConfig(mode="clutter", trials=1, seed=3, pictures=0),
                           world=world)
    (trial,) = record["trials"]
    assert len(trial["objects"]) >= 3 and len(seen) == len(trial["attempts"])
    assert len(trial["cleared"]) >= len(trial["objects"]) - 1  # the oracle's ceiling: at most one left here
    height = world.trial.success_height
    for result, bottoms in seen:
        up = [b for b, (_, z) in bottoms.items() if z >= height]
        assert up == ([result.lifted] if result.success else []), (result, bottoms)
        assert all(z < 0.05 for b, (_, z) in bottoms.items() if b not in up)  # the rest stay on the table
    # the objects counted as cleared are those seen in the air, in order; they are gone from the world, and
    # what it still holds is exactly the objects neither cleared nor pushed out, at rest on the table
    assert trial["cleared"] == [bottoms[r.lifted][0] for r, bottoms in seen if r.success]
    pushed = [n for a in trial["attempts"] for n in a["pushed_out"]]
    left = [m.name for m in world.objects.values()]
    assert sorted(trial["objects"]) == sorted(trial["cleared"] + pushed + left)
    assert all(world.aabb(b)[0][2] < 0.05 for b in world.objects)
    assert record["summary"]["cleared"] == len(trial["cleared"]) and record["summary"]["objects"] == len(
        trial["objects"])


def test_simulate_command_falls_back_to_the_oracle(pb, tmp_path, monkeypatch, capsys):
    from train import simulate

    monkeypatch.chdir(tmp_path)  # no checkpoints/cornell.ckpt here
    record = simulate.main(["--trials", "2", "--seed", "1", "--pictures", "1"])
    out = capsys.readouterr().out
    assert "oracle: no --ckpt given" in out and "95% CI" in out and "attempts/s" in out
    assert record["policy"] == "oracle"
    stored = json.loads((tmp_path / "runs" / "simulate" / "oracle-isolated-test-s1" / "benchmark.json").read_text())
    assert _outcomes(stored) == _outcomes(record) and stored["config"]["seed"] == 1
    # the per-trial lines, the summary line and the file tell the same story
    per_trial = [int(m) for m in re.findall(r"trial \d/2: .*: (\d)/1 grasp\(s\) succeeded", out)]
    assert per_trial == [int(t["success"]) for t in stored["trials"]]
    won, trials = map(int, re.search(r"grasp success [0-9.]+% \((\d+)/(\d+) trials\)", out).groups())
    assert (won, trials) == (sum(per_trial), 2) and won >= 1  # the oracle lifts isolated test objects
    t = stored["summary"]["timing"]
    assert t["attempts_per_s"] == pytest.approx(2 / t["wall_s"]) and f"{t['attempts_per_s']:.2f} attempts/s (" in out


def test_sim_dataset_writes_cornell_samples_of_train_objects(pb, tmp_path):
    from jaxgrasp.data import CornellReader
    from jaxgrasp.sim.dataset import SimDatasetConfig, make_sim_dataset

    info = make_sim_dataset(tmp_path / "sim", SimDatasetConfig(count=1, seed=2, centres=2, angles=3))
    assert info["scenes"] == 1 and info["positives"] >= 1
    sample = CornellReader(tmp_path / "sim")[0]
    # every written grasp is centred on the object in the written depth (above the table, 0.65 m away)
    for rectangle in (*sample.rectangles, *sample.negatives):
        x, y = np.round(np.asarray(rectangle, np.float64).mean(axis=0)).astype(int)
        assert sample.depth[y, x] < 0.645, (x, y, sample.depth[y, x])
    assert sample.depth.shape == (480, 640) and sample.rgb.shape == (480, 640, 3)
    assert len(sample.rectangles) == info["positives"] and len(sample.negatives) == info["negatives"]
    assert set(sample.object_ids.tolist()) <= set(object_split()["train"])
    assert json.loads((tmp_path / "sim" / "metadata.json").read_text())["scenes_per_min"] > 0


@pytest.mark.slow
def test_detector_policy_runs_a_trial(pb, tmp_path):
    """The detector plugs in: a tiny random network's best grasp is executed (its success is not asserted)."""
    from jaxgrasp.checkpoint import save_variables
    from jaxgrasp.detect import GraspDetector
    from jaxgrasp.sim.benchmark import BenchmarkConfig, run_benchmark
    from jaxgrasp.sim.policies import DetectorPolicy
    from tiny_nets import NETWORK, tiny_variables  # tests/ is on sys.path (pytest's rootdir insertion)

    ckpt = tmp_path / "tiny.ckpt"
    save_variables(ckpt, tiny_variables(), NETWORK,
                   config={"use_depth": True, "use_rgb": False, "input_size": 64, "crop_size": 300, "crop": "centre"})
    policy = DetectorPolicy(GraspDetector.from_checkpoint(ckpt, threshold=-math.inf))
    record = run_benchmark(policy, BenchmarkConfig(trials=1, pictures=0))
    (attempt,) = record["trials"][0]["attempts"]
    assert attempt["grasp"] is not None and record["policy"] == "detector" and "tiny.ckpt" in record["source"]
