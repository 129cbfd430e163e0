"""Training data whose labels are checked by trials: scenes of the train objects, many candidate grasps
per scene each tried in simulation from the same saved state, successes written as positive rectangles
and failures as negatives, in the Cornell layout (so CornellReader and every loader read it).

Candidates: for each visible object, centres at the centre of its minimum-area rectangle and at random
pixels of its mask, each at `angles` evenly spaced angles (starting at the smallest-extent angle); the
opening is the object's extent along the closing direction within the jaw's band plus a small margin,
and candidates wider than the gripper are not tried. Each candidate is executed exactly as the benchmark
executes a policy's grasp (`jaxgrasp.sim.benchmark.grasp_target`), after `restoreState` of the settled scene.

Object ids (`cpos_ids.txt`) are the random_urdfs numbers, which name the same object across scenes, so an
object-wise split (jaxgrasp.data.splits) can keep test objects out of training.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time

import numpy as np

from jaxgrasp.data.cornell import write_cornell_sample
from jaxgrasp.grasp import Grasp, grasps_to_rectangles
from jaxgrasp.sim.benchmark import BenchmarkConfig, grasp_target, place_objects, workspace_box
from jaxgrasp.sim.objects import check_models, object_set, object_split
from jaxgrasp.sim.policies import MIN_MASK_PIXELS, mask_grasp
from jaxgrasp.sim.world import SimWorld

METADATA_FILE = "metadata.json"


@dataclasses.dataclass(frozen=True)
class SimDatasetConfig:
    """Scenes of `objects` (1 per scene, or 3-5 with `clutter`), `centres` x `angles` candidates per
    object, `margin_px` added to each side of the extent for the label's opening."""

    count: int = 10
    seed: int = 0
    objects: str = "train"
    clutter: bool = False
    clutter_objects: tuple[int, int] = (3, 5)
    centres: int = 6
    angles: int = 6
    margin_px: float = 4.0
    max_redraws: int = 5  # a scene with no successful grasp is redrawn (from the same rng) this many times

    def __post_init__(self):
        if self.count < 1:
            raise ValueError(f"count must be at least 1, got {self.count}")
        if self.seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {self.seed}")
        if self.centres < 1 or self.angles < 1:
            raise ValueError(f"centres and angles must be at least 1, got {self.centres}, {self.angles}")


def extent_along(mask: np.ndarray, x: float, y: float, angle: float, band_px: float) -> float:
    """The mask's extent (pixels, edge to edge) along the closing direction of `angle` through (x, y),
    counting the pixels within band_px / 2 of that line (the fingers' width); 0 for an empty band."""
    ys, xs = np.nonzero(mask)
    d = np.array([math.cos(angle), -math.sin(angle)])
    rel = np.stack([xs - x, ys - y], axis=1)
    across = np.abs(rel @ np.array([-d[1], d[0]]))
    along = rel[across <= band_px / 2] @ d
    return float(along.max() - along.min() + 1.0) if along.size else 0.0


def candidates(seg: np.ndarray, body: int, rng: np.random.Generator, config: SimDatasetConfig,
               jaw_px: float, max_px: float) -> list[Grasp]:
    """Candidate pixel grasps on one object (see the module docstring)."""
    mask = seg == body
    if int(mask.sum()) < MIN_MASK_PIXELS:
        return []
    base = mask_grasp(mask, jaw_px)
    ys, xs = np.nonzero(mask)
    picks = rng.choice(len(xs), size=min(config.centres - 1, len(xs)), replace=False)
    centres = [(base.x, base.y)] + [(float(xs[i]), float(ys[i])) for i in picks]
    out = []
    for cx, cy in centres:
        for k in range(config.angles):
            angle = base.angle + k * math.pi / config.angles
            width = extent_along(mask, cx, cy, angle, jaw_px) + 2 * config.margin_px
            if 0 < width <= max_px:
                out.append(Grasp(cx, cy, angle, width, jaw_px))
    return out


def make_sim_dataset(out: str | os.PathLike, config: SimDatasetConfig | None = None, *, world: SimWorld | None = None,
                     progress=None) -> dict:
    """Write `config.count` scenes to `out` (sample i in folder {(100+i)//100:02d} as pcd{100+i:04d}, as the
    real Cornell set and train.make_synthetic do) and metadata.json; returns counts and timing."""
    config = config or SimDatasetConfig()
    models = object_set(config.objects)
    check_models(models)
    out = os.fspath(out)
    os.makedirs(out, exist_ok=True)
    own = world is None
    world = world or SimWorld()
    bench = BenchmarkConfig()  # the benchmark's executor settings, so labels mean what the benchmark does
    box = workspace_box(world.camera, bench.workspace_px)
    start = time.perf_counter()
    totals = {"scenes": 0, "redrawn": 0, "tries": 0, "positives": 0, "negatives": 0}
    try:
        for i in range(config.count):
            rng = np.random.default_rng([config.seed, i])
            for _ in range(config.max_redraws + 1):
                scene = _one_scene(world, models, rng, config, bench, box)
                totals["tries"] += scene["tries"]
                if scene["positives"]:
                    break
                totals["redrawn"] += 1
            index = 100 + i
            pos, neg = scene["positives"], scene["negatives"]
            write_cornell_sample(os.path.join(out, f"{index // 100:02d}"), index, rgb=scene["rgb"],
                                 depth=scene["depth"],
                                 rectangles=grasps_to_rectangles([g for g, _ in pos]),
                                 negatives=grasps_to_rectangles(neg),
                                 object_ids=np.array([oid for _, oid in pos], dtype=np.int64))
            totals["scenes"] += 1
            totals["positives"] += len(pos)
            totals["negatives"] += len(neg)
            if progress is not None:
                progress(i, scene)
    finally:
        if own:
            world.close()
    seconds = time.perf_counter() - start
    info = {**totals, "seconds": seconds, "scenes_per_min": 60 * totals["scenes"] / seconds,
            "tries_per_s": totals["tries"] / seconds, "config": dataclasses.asdict(config),
            "executor": {"depth_offset": bench.depth_offset, "opening_margin": bench.opening_margin,
                         "gripper": dataclasses.asdict(world.gripper_config),
                         "trial_rules": dataclasses.asdict(world.trial)},
            "object_split": {"train_count": len(object_split()["train"]), "test": object_split()["test"]},
            "labels": "cpos: grasps that lifted the object in simulation; cneg: candidates that did not; cpos_ids: "
                      "random_urdfs number of the object lifted"}
    with open(os.path.join(out, METADATA_FILE), "w") as f:
        json.dump(info, f, indent=1)
    return info


def _one_scene(world, models, rng, config: SimDatasetConfig, bench: BenchmarkConfig, box) -> dict:
    count = int(rng.integers(config.clutter_objects[0], config.clutter_objects[1] + 1)) if config.clutter else 1
    place_objects(world, models, count, rng, bench.clutter_range if config.clutter else bench.isolated_range, box)
    obs = world.render()
    state = world.save_state()
    objects = dict(world.objects)
    mpp = world.camera.metres_per_pixel()
    jaw_px = world.gripper_config.finger_width / mpp
    max_px = (world.gripper_config.max_opening - bench.opening_margin) / mpp
    positives, negatives, tries = [], [], 0
    try:
        for body in objects:
            for g in candidates(obs.seg, body, rng, config, jaw_px, max_px):
                world.restore_state(state, objects)
                target, _ = grasp_target(world.camera, g, obs.depth, depth_offset=bench.depth_offset,
                                         opening_margin=bench.opening_margin,
                                         max_opening=world.gripper_config.max_opening)
                result = world.execute(target)
                tries += 1
                if result.success:
                    positives.append((g, int(objects[result.lifted].id)))
                else:
                    negatives.append(g)
    finally:
        world.restore_state(state, objects)
        world.remove_state(state)
    return {"rgb": obs.rgb, "depth": obs.depth, "positives": positives, "negatives": negatives, "tries": tries,
            "objects": [m.name for m in objects.values()]}
