"""The pybullet world: a table, objects dropped on it, a top-down depth camera and a free-floating
parallel-jaw gripper moved by a fixed constraint.

pybullet is imported here, lazily by jaxgrasp.sim, in DIRECT mode (no window) with the CPU renderer
(ER_TINY_RENDERER), so it runs on any machine. Every call names this world's own physics client, so several
worlds can live in one process. Lengths are metres, the base frame is the world frame (the table top is
z = 0) and the gripper frame is that of jaxgrasp.robot's grasps: x closing, y along the jaws, z approach.
"""

from __future__ import annotations

import dataclasses
import os

import numpy as np

from jaxgrasp.robot.transforms import matrix_to_quaternion
from jaxgrasp.sim.camera import SimCamera, gl_list, linearise_depth
from jaxgrasp.sim.objects import ObjectModel, data_path

try:
    import pybullet as p
except ImportError:  # pragma: no cover - jaxgrasp.sim's __init__ says how to install it
    raise ImportError("jaxgrasp.sim needs pybullet: pip install 'jaxgrasp[sim]' (or pip install pybullet)") from None

PARK = (0.0, 0.0, 1.5)  # where the gripper waits while the camera renders (outside the view frustum)


@dataclasses.dataclass(frozen=True)
class GripperConfig:
    """A parallel-jaw gripper like a WSG-50: max opening (m), finger size (thickness along the closing
    axis, width along the jaws, length along the approach), grip force (N) and motion speeds (m/s)."""

    max_opening: float = 0.11
    finger_thickness: float = 0.01
    finger_width: float = 0.024
    finger_length: float = 0.05
    force: float = 40.0
    close_speed: float = 0.15
    move_speed: float = 0.5
    mass: float = 0.5
    finger_mass: float = 0.05
    friction: float = 1.0
    constraint_force: float = 150.0


@dataclasses.dataclass(frozen=True)
class TrialConfig:
    """How a grasp is executed and judged: start height of the approach, distance the fingertips stay
    above the table, the lift and hold, and the success rule (object at least `success_height` above the
    table and touching both fingers)."""

    approach_height: float = 0.25
    table_clearance: float = 0.004
    lift: float = 0.15
    hold_seconds: float = 1.0
    close_seconds: float = 0.5
    success_height: float = 0.10
    blocked_lag: float = 0.01  # stop descending when the gripper trails its target by this much (a collision)


@dataclasses.dataclass(frozen=True)
class PhysicsConfig:
    timestep: float = 1.0 / 240.0
    solver_iterations: int = 50
    settle_seconds: float = 1.5  # at most; settling stops early when everything is at rest
    drop_gap: float = 0.01  # an object starts this far above whatever lies below its footprint


@dataclasses.dataclass(frozen=True)
class Observation:
    """One rendered frame: depth (H, W) float32 z-depth in metres, rgb (H, W, 3) uint8, seg (H, W) int32
    body ids (the table's id on the table, -1 where nothing was drawn)."""

    depth: np.ndarray
    rgb: np.ndarray
    seg: np.ndarray


@dataclasses.dataclass(frozen=True)
class GraspTarget:
    """A gripper pose in the base frame (position of the fingertip centre, rotation with columns closing,
    jaw, approach) and the opening (m) to descend with."""

    position: np.ndarray
    rotation: np.ndarray
    opening: float


@dataclasses.dataclass(frozen=True)
class GraspResult:
    """What one executed grasp did: success, the body lifted (or None), whether the descent was blocked,
    the fingertip height reached (m) and the simulated seconds it took."""

    success: bool
    lifted: int | None
    blocked: bool
    reached_z: float
    sim_seconds: float


class SimWorld:
    """Table, objects, camera and gripper in one pybullet DIRECT client. `reset()` empties the world to
    the table and the parked gripper; the same calls after the same reset give the same result."""

    def __init__(self, camera: SimCamera | None = None, gripper: GripperConfig | None = None,
                 trial: TrialConfig | None = None, physics: PhysicsConfig | None = None):
        self.camera = camera or SimCamera()
        self.gripper_config = gripper or GripperConfig()
        self.trial = trial or TrialConfig()
        self.physics = physics or PhysicsConfig()
        self.client = p.connect(p.DIRECT)
        self._root = data_path()
        self._view = gl_list(self.camera.view)
        self._projection = gl_list(self.camera.projection)
        self.objects: dict[int, ObjectModel] = {}  # body id -> its model, in the order added
        self.reset()

    # -- lifetime ----------------------------------------------------------------------------------------
    def close(self) -> None:
        if self.client is not None and p.isConnected(self.client):
            p.disconnect(self.client)
        self.client = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def reset(self) -> None:
        c = self.client
        p.resetSimulation(physicsClientId=c)
        p.setGravity(0, 0, -9.81, physicsClientId=c)
        p.setPhysicsEngineParameter(fixedTimeStep=self.physics.timestep,
                                    numSolverIterations=self.physics.solver_iterations,
                                    deterministicOverlappingPairs=1, physicsClientId=c)
        self.table = self._make_table()
        self.gripper, self.fingers, self.constraint = self._make_gripper()
        self.objects = {}

    def _make_table(self) -> int:
        c = self.client
        half = (0.6, 0.6, 0.02)
        shape = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=c)
        visual = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=(0.75, 0.72, 0.65, 1), physicsClientId=c)
        body = p.createMultiBody(0, shape, visual, basePosition=(0, 0, -half[2]), physicsClientId=c)
        p.changeDynamics(body, -1, lateralFriction=0.8, physicsClientId=c)
        return body

    def _make_gripper(self) -> tuple[int, tuple[int, int], int]:
        """Palm and two prismatic fingers (joint value = a finger's inner face's distance from the centre).
        The base frame is the fingertip centre: fingers span z in [-finger_length, 0], the palm lies behind."""
        c, g = self.client, self.gripper_config
        palm_half = (g.max_opening / 2 + g.finger_thickness, g.finger_width / 2, 0.01)
        palm_at = (0, 0, -g.finger_length - palm_half[2])
        palm = p.createCollisionShape(p.GEOM_BOX, halfExtents=palm_half, collisionFramePosition=palm_at,
                                      physicsClientId=c)
        palm_v = p.createVisualShape(p.GEOM_BOX, halfExtents=palm_half, visualFramePosition=palm_at,
                                     rgbaColor=(0.3, 0.3, 0.3, 1), physicsClientId=c)
        finger_half = (g.finger_thickness / 2, g.finger_width / 2, g.finger_length / 2)
        shapes, visuals = [], []
        for side in (-1.0, 1.0):
            offset = (side * finger_half[0], 0, -finger_half[2])
            shapes.append(p.createCollisionShape(p.GEOM_BOX, halfExtents=finger_half, collisionFramePosition=offset,
                                                 physicsClientId=c))
            visuals.append(p.createVisualShape(p.GEOM_BOX, halfExtents=finger_half, visualFramePosition=offset,
                                               rgbaColor=(0.8, 0.2, 0.2, 1), physicsClientId=c))
        body = p.createMultiBody(
            g.mass, palm, palm_v, basePosition=PARK,
            linkMasses=[g.finger_mass] * 2, linkCollisionShapeIndices=shapes, linkVisualShapeIndices=visuals,
            linkPositions=[(0, 0, 0)] * 2, linkOrientations=[(0, 0, 0, 1)] * 2,
            linkInertialFramePositions=[(0, 0, 0)] * 2, linkInertialFrameOrientations=[(0, 0, 0, 1)] * 2,
            linkParentIndices=[0, 0], linkJointTypes=[p.JOINT_PRISMATIC] * 2,
            linkJointAxis=[(-1, 0, 0), (1, 0, 0)], physicsClientId=c)
        for link in (-1, 0, 1):
            p.changeDynamics(body, link, lateralFriction=g.friction, spinningFriction=0.002, frictionAnchor=1,
                             physicsClientId=c)
        for j in (0, 1):
            p.changeDynamics(body, j, jointLowerLimit=0.0, jointUpperLimit=g.max_opening / 2, physicsClientId=c)
        constraint = p.createConstraint(body, -1, -1, -1, p.JOINT_FIXED, (0, 0, 0), (0, 0, 0), PARK, physicsClientId=c)
        p.changeConstraint(constraint, PARK, maxForce=g.constraint_force, physicsClientId=c)
        self._set_fingers(body, g.max_opening / 2, reset=True)
        return body, (0, 1), constraint

    # -- objects -----------------------------------------------------------------------------------------
    def add_object(self, model: ObjectModel, rng: np.random.Generator, xy_range: float) -> int:
        """Load `model` at a random scale, position (|x|, |y| <= xy_range) and orientation, its lowest
        point `drop_gap` above whatever it would fall on; call `settle()` after adding."""
        c = self.client
        scale = float(rng.uniform(*model.scale))
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        xy = rng.uniform(-xy_range, xy_range, size=2)
        body = p.loadURDF(os.path.join(self._root, model.urdf), (0, 0, 1.0), tuple(q), globalScaling=scale,
                          physicsClientId=c)
        # Sleeping: an object at rest costs (almost) nothing per step until something touches it.
        p.changeDynamics(body, -1, activationState=p.ACTIVATION_STATE_ENABLE_SLEEPING, physicsClientId=c)
        if model.mass is not None:
            p.changeDynamics(body, -1, mass=model.mass, physicsClientId=c)
        lo, hi = np.array(p.getAABB(body, physicsClientId=c))
        floor = 0.0
        for other in self.objects:
            olo, ohi = np.array(p.getAABB(other, physicsClientId=c))
            half = (hi[:2] - lo[:2]) / 2
            if np.all(np.abs(xy - (olo[:2] + ohi[:2]) / 2) < half + (ohi[:2] - olo[:2]) / 2):
                floor = max(floor, ohi[2])
        centre = (lo + hi) / 2
        position = (xy[0] - centre[0], xy[1] - centre[1], 1.0 + floor + self.physics.drop_gap - lo[2])
        p.resetBasePositionAndOrientation(body, position, tuple(q), physicsClientId=c)
        self.objects[body] = model
        return body

    def settle(self, seconds: float | None = None) -> float:
        """Step until every object rests (checked every 0.1 s) or `seconds` (default physics.settle_seconds)
        pass; returns the simulated seconds."""
        seconds = self.physics.settle_seconds if seconds is None else seconds
        dt = self.physics.timestep
        chunk = max(1, int(round(0.1 / dt)))
        steps = 0
        while steps * dt < seconds:
            for _ in range(chunk):
                p.stepSimulation(physicsClientId=self.client)
            steps += chunk
            if all(self._at_rest(b) for b in self.objects):
                break
        return steps * dt

    def _at_rest(self, body: int) -> bool:
        v, w = p.getBaseVelocity(body, physicsClientId=self.client)
        return float(np.linalg.norm(v)) < 5e-3 and float(np.linalg.norm(w)) < 5e-2

    def remove_object(self, body: int) -> None:
        p.removeBody(body, physicsClientId=self.client)
        self.objects.pop(body, None)

    def aabb(self, body: int) -> np.ndarray:
        """(2, 3) lower and upper corner of a body's bounding box."""
        return np.array(p.getAABB(body, physicsClientId=self.client))

    def centre_pixel(self, body: int) -> np.ndarray | None:
        """(x, y) pixel of the centre of the body's bounding box, or None when the body fell off the table."""
        lo, hi = self.aabb(body)
        if hi[2] < -0.01:
            return None
        return self.camera.pixel_of((lo + hi) / 2)

    # -- camera ------------------------------------------------------------------------------------------
    def render(self) -> Observation:
        """The camera's frame (the gripper is parked outside the view first)."""
        self.park()
        h, w = self.camera.shape
        _, _, rgba, buffer, seg = p.getCameraImage(w, h, self._view, self._projection, renderer=p.ER_TINY_RENDERER,
                                                   physicsClientId=self.client)
        rgb = np.asarray(rgba, dtype=np.uint8).reshape(h, w, 4)[:, :, :3].copy()
        depth = linearise_depth(np.asarray(buffer, dtype=np.float32).reshape(h, w), self.camera.near, self.camera.far)
        return Observation(depth=depth, rgb=rgb, seg=np.asarray(seg, dtype=np.int32).reshape(h, w))

    # -- state -------------------------------------------------------------------------------------------
    def save_state(self) -> int:
        return p.saveState(physicsClientId=self.client)

    def restore_state(self, state: int, objects: dict[int, ObjectModel] | None = None) -> None:
        """Back to a saved state; `objects` (the `objects` dict when it was saved) if bodies were removed since
        (a removed body cannot come back: keep bodies and move them instead when you mean to restore)."""
        p.restoreState(stateId=state, physicsClientId=self.client)
        if objects is not None:
            self.objects = dict(objects)

    def remove_state(self, state: int) -> None:
        p.removeState(state, physicsClientId=self.client)

    # -- gripper -----------------------------------------------------------------------------------------
    def park(self) -> None:
        c = self.client
        p.resetBasePositionAndOrientation(self.gripper, PARK, (0, 0, 0, 1), physicsClientId=c)
        p.resetBaseVelocity(self.gripper, (0, 0, 0), (0, 0, 0), physicsClientId=c)
        p.changeConstraint(self.constraint, PARK, (0, 0, 0, 1), maxForce=self.gripper_config.constraint_force,
                           physicsClientId=c)

    def _set_fingers(self, body: int, half_opening: float, reset: bool = False, force: float | None = None) -> None:
        c, g = self.client, self.gripper_config
        for j in (0, 1):
            if reset:
                p.resetJointState(body, j, half_opening, 0.0, physicsClientId=c)
            p.setJointMotorControl2(body, j, p.POSITION_CONTROL, targetPosition=half_opening,
                                    force=g.force if force is None else force, maxVelocity=g.close_speed,
                                    physicsClientId=c)

    def finger_contacts(self, body: int) -> tuple[bool, bool]:
        """Whether the body touches the left and the right finger."""
        return tuple(bool(p.getContactPoints(self.gripper, body, linkIndexA=j, physicsClientId=self.client))
                     for j in self.fingers)

    def gripper_position(self) -> np.ndarray:
        return np.array(p.getBasePositionAndOrientation(self.gripper, physicsClientId=self.client)[0])

    def _move(self, start: np.ndarray, end: np.ndarray, orn, guard: bool) -> tuple[np.ndarray, bool, int]:
        """Move the constraint target from start to end at move_speed; with `guard`, stop where the gripper
        trails the target by blocked_lag (it hit something). Returns (last target, blocked, steps)."""
        c, g, dt = self.client, self.gripper_config, self.physics.timestep
        n = max(1, int(np.ceil(np.linalg.norm(end - start) / (g.move_speed * dt))))
        target = start
        for i in range(1, n + 1):
            target = start + (end - start) * (i / n)
            p.changeConstraint(self.constraint, tuple(target), orn, maxForce=g.constraint_force, physicsClientId=c)
            p.stepSimulation(physicsClientId=c)
            if guard and np.linalg.norm(self.gripper_position() - target) > self.trial.blocked_lag:
                target = self.gripper_position()
                p.changeConstraint(self.constraint, tuple(target), orn, maxForce=g.constraint_force, physicsClientId=c)
                return target, True, i
        return target, False, n

    def _steps(self, seconds: float) -> int:
        n = int(round(seconds / self.physics.timestep))
        for _ in range(n):
            p.stepSimulation(physicsClientId=self.client)
        return n

    def _close(self) -> int:
        """Step while the fingers close: at most close_seconds, less once both have stopped (touching the
        object, or each other) for 0.05 s. Returns the steps taken."""
        c, dt = self.client, self.physics.timestep
        limit, still, need = int(round(self.trial.close_seconds / dt)), 0, max(1, int(round(0.05 / dt)))
        for n in range(1, limit + 1):
            p.stepSimulation(physicsClientId=c)
            moving = any(abs(p.getJointState(self.gripper, j, physicsClientId=c)[1]) > 2e-3 for j in self.fingers)
            still = 0 if moving else still + 1
            if still >= need and n * dt >= 0.1:
                return n
        return limit

    def execute(self, target: GraspTarget) -> GraspResult:
        """Approach from above with the fingers at `target.opening`, descend to the target (guarded), close
        with the set force, lift, hold, and judge: success when some object is `success_height` above the
        table and touches both fingers. The gripper is parked again afterwards (objects stay where they are)."""
        c, g, t = self.client, self.gripper_config, self.trial
        rotation = np.asarray(target.rotation, dtype=np.float64)
        orn = tuple(matrix_to_quaternion(rotation))
        goal = np.array(target.position, dtype=np.float64)
        goal[2] = max(goal[2], t.table_clearance)
        above = goal.copy()
        above[2] = max(t.approach_height, goal[2])
        half = float(np.clip(target.opening, 0.0, g.max_opening)) / 2
        p.resetBasePositionAndOrientation(self.gripper, tuple(above), orn, physicsClientId=c)
        p.resetBaseVelocity(self.gripper, (0, 0, 0), (0, 0, 0), physicsClientId=c)
        p.changeConstraint(self.constraint, tuple(above), orn, maxForce=g.constraint_force, physicsClientId=c)
        self._set_fingers(self.gripper, half, reset=True)
        steps = 1
        p.stepSimulation(physicsClientId=c)
        reached, blocked, n = self._move(above, goal, orn, guard=True)
        steps += n + self._steps(0.05)
        reached_z = float(self.gripper_position()[2])
        self._set_fingers(self.gripper, 0.0)
        steps += self._close()
        lifted_to = reached + np.array([0.0, 0.0, t.lift])
        _, _, n = self._move(reached, lifted_to, orn, guard=False)
        steps += n + self._steps(t.hold_seconds)
        lifted = None
        for body in self.objects:
            if self.aabb(body)[0][2] >= t.success_height and all(self.finger_contacts(body)):
                lifted = body
                break
        self._set_fingers(self.gripper, half, reset=True)
        self.park()
        return GraspResult(success=lifted is not None, lifted=lifted, blocked=blocked, reached_z=reached_z,
                           sim_seconds=steps * self.physics.timestep)
