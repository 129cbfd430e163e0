"""Grasp trials in simulation and the benchmark over many: success rates with Wilson intervals, timing,
a JSON record and pictures of a few trials.

A trial draws its scene from `numpy.random.default_rng([seed, trial])` and starts from `world.reset()`, so
each trial is the same whatever ran before it: the whole run is a function of the seed.

Modes
* isolated: one object per trial, one attempt; success rate = successful trials / trials.
* clutter: `clutter_objects` objects dropped together; attempts until the workspace is clear, or
  `max_failures` attempts in a row fail (or `max_attempts` in all); reports grasp success per attempt and
  the share of objects cleared (lifted out; an object pushed out of the workspace is not cleared).

The pixel grasp of a policy becomes a gripper pose through jaxgrasp.robot (depth_at, pixel_grasp_in_base
with the camera pose known in the simulator as T_base_end and T_end_cam = identity), the fingertips
`depth_offset` deeper than the surface seen at the grasp centre (never closer than the clearance to the
table) and the gripper opened `opening_margin` wider than the grasp.
"""

from __future__ import annotations

import dataclasses
import json
import os
import pathlib
import time

import cv2
import numpy as np

from jaxgrasp.grasp import Grasp
from jaxgrasp.robot.camera import depth_at
from jaxgrasp.robot.chain import pixel_grasp_in_base
from jaxgrasp.sim.camera import SimCamera
from jaxgrasp.sim.objects import OBJECT_SETS, ObjectModel, check_models, object_set, object_split
from jaxgrasp.sim.policies import Policy, SceneView
from jaxgrasp.sim.stats import wilson_interval
from jaxgrasp.sim.world import GraspResult, GraspTarget, SimWorld

MODES = ("isolated", "clutter")


@dataclasses.dataclass(frozen=True)
class BenchmarkConfig:
    """One benchmark run. Ranges are metres from the table centre; `workspace_px` is the side of the
    square at the image centre where objects must come to rest (the detector's default 300 px crop)."""

    mode: str = "isolated"
    objects: str = "test"
    trials: int = 20
    seed: int = 0
    clutter_objects: int = 5
    max_failures: int = 3
    max_attempts: int | None = None  # clutter: default 2 * clutter_objects + max_failures
    isolated_range: float = 0.05
    clutter_range: float = 0.08
    workspace_px: int = 300
    depth_offset: float = 0.03
    opening_margin: float = 0.02
    pictures: int = 4  # trials whose attempts are drawn as PNGs

    def __post_init__(self):
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {self.mode!r}")
        if self.objects not in OBJECT_SETS:
            raise ValueError(f"objects must be one of {OBJECT_SETS}, got {self.objects!r}")
        if self.trials < 1:
            raise ValueError(f"trials must be at least 1, got {self.trials}")
        if self.seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {self.seed}")
        if self.clutter_objects < 1 or self.max_failures < 1:
            raise ValueError("clutter_objects and max_failures must be at least 1")

    @property
    def attempt_limit(self) -> int:
        if self.mode == "isolated":
            return 1
        return self.max_attempts or 2 * self.clutter_objects + self.max_failures


def workspace_box(camera: SimCamera, side_px: int) -> tuple[int, int, int, int]:
    """(x0, y0, x1, y1) of the side_px square at the principal point, clipped to the image."""
    h, w = camera.shape
    cx, cy, half = camera.intrinsics.cx, camera.intrinsics.cy, side_px / 2
    return (max(0, int(round(cx - half))), max(0, int(round(cy - half))),
            min(w, int(round(cx + half))), min(h, int(round(cy + half))))


def grasp_target(camera: SimCamera, grasp: Grasp, depth: np.ndarray, *, depth_offset: float = 0.03,
                 opening_margin: float = 0.02, max_opening: float = 0.11) -> tuple[GraspTarget, float]:
    """(gripper target in the base frame, depth read at the grasp centre) of a pixel grasp, through
    jaxgrasp.robot's chain with T_base_end = the camera's pose and T_end_cam = identity."""
    h, w = depth.shape
    x, y = float(np.clip(grasp.x, 0, w - 1)), float(np.clip(grasp.y, 0, h - 1))
    d = depth_at(depth, x, y)
    g = dataclasses.replace(grasp, x=x, y=y)
    robot = pixel_grasp_in_base(g, d, camera.intrinsics, camera.T_base_cam, np.eye(4), depth_offset=depth_offset)
    opening = float(np.clip(robot.width + opening_margin, 0.0, max_opening))
    return GraspTarget(position=np.array(robot.position), rotation=np.array(robot.rotation), opening=opening), d


def place_objects(world: SimWorld, models: tuple[ObjectModel, ...], count: int, rng: np.random.Generator,
                  xy_range: float, box: tuple[int, int, int, int], tries: int = 5) -> list[str]:
    """Reset the world, drop `count` random models, let them settle and remove those that came to rest
    outside `box` (pixels) or off the table; redraw (up to `tries` times) when none is left."""
    for _ in range(tries):
        world.reset()
        for _ in range(count):
            world.add_object(models[int(rng.integers(len(models)))], rng, xy_range)
        world.settle()
        remove_outside(world, box)
        if world.objects:
            return [m.name for m in world.objects.values()]
    raise RuntimeError(f"place_objects: no object came to rest inside the workspace {box} in {tries} tries")


def remove_outside(world: SimWorld, box: tuple[int, int, int, int]) -> list[str]:
    """Remove the objects whose centre lies outside the pixel box (or below the table); their names."""
    x0, y0, x1, y1 = box
    gone = []
    for body in list(world.objects):
        c = world.centre_pixel(body)
        if c is None or not (x0 <= c[0] < x1 and y0 <= c[1] < y1):
            gone.append(world.objects[body].name)
            world.remove_object(body)
    return gone


def attempt(world: SimWorld, policy: Policy, rng: np.random.Generator, config: BenchmarkConfig,
            box: tuple[int, int, int, int], failures: int = 0) -> dict:
    """Render, ask the policy, execute. Returns a record with the grasp (frame pixels), the target, the
    result and the seconds spent rendering, in the policy and in physics; 'observation' holds the frame."""
    t0 = time.perf_counter()
    obs = world.render()
    t1 = time.perf_counter()
    view = SceneView(depth=obs.depth, rgb=obs.rgb, seg=obs.seg, objects=tuple(world.objects), failures=failures,
                     workspace=box, fx=world.camera.intrinsics.fx)
    grasp = policy.propose(view, rng)
    t2 = time.perf_counter()
    record = {"grasp": None, "success": False, "lifted": None, "blocked": False,
              "render_s": t1 - t0, "policy_s": t2 - t1, "physics_s": 0.0, "observation": obs}
    if grasp is None:
        return record
    target, d = grasp_target(world.camera, grasp, obs.depth, depth_offset=config.depth_offset,
                             opening_margin=config.opening_margin, max_opening=world.gripper_config.max_opening)
    result: GraspResult = world.execute(target)
    record.update(
        grasp={"x": grasp.x, "y": grasp.y, "angle": grasp.angle, "width": grasp.width, "length": grasp.length,
               "quality": grasp.quality},
        depth=d, target={"position": target.position.tolist(), "opening": target.opening},
        success=result.success, lifted=world.objects[result.lifted].name if result.lifted is not None else None,
        lifted_body=result.lifted, blocked=result.blocked, reached_z=result.reached_z, sim_s=result.sim_seconds,
        physics_s=time.perf_counter() - t2)
    return record


def run_trial(world: SimWorld, models: tuple[ObjectModel, ...], policy: Policy, config: BenchmarkConfig,
              index: int) -> dict:
    """One trial (scene from rng [seed, index]); 'attempts' are the attempt records in order."""
    rng = np.random.default_rng([config.seed, index])
    box = workspace_box(world.camera, config.workspace_px)
    t0 = time.perf_counter()
    isolated = config.mode == "isolated"
    names = place_objects(world, models, 1 if isolated else config.clutter_objects, rng,
                          config.isolated_range if isolated else config.clutter_range, box)
    setup_s = time.perf_counter() - t0
    attempts, failures, cleared = [], 0, []
    while world.objects and len(attempts) < config.attempt_limit and failures < config.max_failures:
        rec = attempt(world, policy, rng, config, box, failures)
        attempts.append(rec)
        if rec["success"]:
            cleared.append(rec["lifted"])
            world.remove_object(rec["lifted_body"])
            failures = 0
        else:
            failures += 1
        if config.mode == "clutter" and world.objects:
            world.settle(0.5)
        rec["pushed_out"] = remove_outside(world, box)
    return {"trial": index, "objects": names, "cleared": cleared, "attempts": attempts, "setup_s": setup_s,
            "success": bool(attempts and attempts[0]["success"]) if config.mode == "isolated" else None,
            "seconds": time.perf_counter() - t0}


def summarise(trials: list[dict], config: BenchmarkConfig, wall_s: float, max_opening: float) -> dict:
    attempts = [a for t in trials for a in t["attempts"]]
    successes = sum(a["success"] for a in attempts)
    mean = lambda key: float(np.mean([a[key] for a in attempts])) if attempts else 0.0  # noqa: E731
    tried = [a for a in attempts if a["grasp"] is not None]
    summary = {"attempts": len(attempts), "successes": int(successes),
               "no_grasp": len(attempts) - len(tried), "blocked": sum(bool(a["blocked"]) for a in tried),
               # a grasp wider than the gripper opens it fully: many of these flatter a policy's widths
               "opening_at_max": sum(a["target"]["opening"] >= max_opening - 1e-9 for a in tried),
               "grasp_success_rate": successes / len(attempts) if attempts else 0.0,
               "grasp_success_ci95": list(wilson_interval(successes, len(attempts)))}
    if config.mode == "isolated":
        won = sum(bool(t["success"]) for t in trials)
        summary.update(trials=len(trials), success_rate=won / len(trials),
                       success_ci95=list(wilson_interval(won, len(trials))))
    else:
        objects = sum(len(t["objects"]) for t in trials)
        cleared = sum(len(t["cleared"]) for t in trials)
        summary.update(trials=len(trials), objects=objects, cleared=cleared, cleared_rate=cleared / max(objects, 1),
                       cleared_ci95=list(wilson_interval(cleared, objects)))
    summary["timing"] = {
        "wall_s": wall_s, "attempts_per_s": len(attempts) / wall_s if wall_s > 0 else 0.0,
        "mean_trial_s": float(np.mean([t["seconds"] for t in trials])),
        "mean_setup_s": float(np.mean([t["setup_s"] for t in trials])),
        "mean_attempt_s": mean("render_s") + mean("policy_s") + mean("physics_s"),
        "mean_render_s": mean("render_s"), "mean_policy_s": mean("policy_s"), "mean_physics_s": mean("physics_s"),
    }
    return summary


def draw_attempt(obs, grasp: dict | None, success: bool, box: tuple[int, int, int, int]) -> np.ndarray:
    """(H, W, 3) RGB picture: the depth frame in grey (stretched from its nearest point to the table),
    the workspace square in yellow and the grasp (green success, red failure; jaws in cyan)."""
    d = obs.depth
    lo, hi = float(np.min(d)), float(np.percentile(d, 99))
    grey = (255 * (1 - np.clip((d - lo) / max(hi - lo, 1e-6), 0, 1))).astype(np.uint8)
    out = np.repeat(grey[:, :, None], 3, axis=2)
    cv2.rectangle(out, box[:2], (box[2] - 1, box[3] - 1), (255, 220, 0), 1)
    if grasp is not None:
        corners = Grasp(grasp["x"], grasp["y"], grasp["angle"], grasp["width"], grasp["length"]).to_rectangle()
        pts = [tuple(int(round(v)) for v in c) for c in corners]
        colour = (40, 220, 40) if success else (255, 40, 40)
        for a, b, col in ((0, 1, colour), (2, 3, colour), (1, 2, (40, 200, 255)), (3, 0, (40, 200, 255))):
            cv2.line(out, pts[a], pts[b], col, 2, cv2.LINE_AA)
    cv2.putText(out, "success" if success else ("no grasp" if grasp is None else "failure"), (box[0] + 4, box[1] + 16),
                cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 0), 1, cv2.LINE_AA)
    return out


def run_benchmark(policy: Policy, config: BenchmarkConfig, out_dir: str | os.PathLike | None = None, *,
                  world: SimWorld | None = None, progress=None) -> dict:
    """Run `config.trials` trials of `policy`; returns the record (config, object split, per-trial results
    and the summary). With out_dir, writes `benchmark.json` and PNGs of the first `config.pictures` trials."""
    from jaxgrasp.data.images import write_rgb

    models = object_set(config.objects)
    check_models(models)
    own = world is None
    world = world or SimWorld()
    box = workspace_box(world.camera, config.workspace_px)
    out = pathlib.Path(out_dir) if out_dir is not None else None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    try:
        world.reset()
        t = time.perf_counter()
        empty = world.render()  # warm-up: the first policy call may compile (the detector's JAX forward)
        policy.propose(SceneView(empty.depth, empty.rgb, empty.seg, (), 0, box), np.random.default_rng(0))
        warmup_s = time.perf_counter() - t
        trials, pictures = [], []
        start = time.perf_counter()
        for i in range(config.trials):
            trial = run_trial(world, models, policy, config, i)
            for j, a in enumerate(trial["attempts"]):
                obs = a.pop("observation")
                a.pop("lifted_body", None)
                if out is not None and i < config.pictures:
                    path = out / f"trial{i:03d}_attempt{j}.png"
                    write_rgb(path, draw_attempt(obs, a["grasp"], a["success"], box))
                    pictures.append(str(path))
            trials.append(trial)
            if progress is not None:
                progress(i, trial)
        wall_s = time.perf_counter() - start
    finally:
        if own:
            world.close()
    import pybullet

    split = object_split()
    record = {
        "policy": getattr(policy, "name", type(policy).__name__), "source": getattr(getattr(policy, "detector", None),
                                                                                 "source", None),
        "finger_clearance": (dataclasses.asdict(policy.clearance)
                             if getattr(policy, "clearance", None) is not None else None),
        "config": dataclasses.asdict(config), "camera": {"height_m": world.camera.height,
                                                        "intrinsics": dataclasses.asdict(world.camera.intrinsics)},
        "gripper": dataclasses.asdict(world.gripper_config), "trial_rules": dataclasses.asdict(world.trial),
        "physics": dataclasses.asdict(world.physics), "pybullet_api": pybullet.getAPIVersion(),
        "object_split": {"test": split["test"], "train_count": len(split["train"]),
                         "rule": "seeded permutation of random_urdfs ids (jaxgrasp.sim.objects.object_split)"},
        "household": [m.name for m in object_set("household")],
        "warmup_s": warmup_s, "summary": summarise(trials, config, wall_s, world.gripper_config.max_opening),
        "trials": trials, "pictures": pictures,
    }
    if out is not None:
        (out / "benchmark.json").write_text(json.dumps(record, indent=1, default=_json_default))
        record["json"] = str(out / "benchmark.json")
    return record


def _json_default(value):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"not JSON-serialisable: {type(value).__name__}")
