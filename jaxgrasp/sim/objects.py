"""The objects the simulator grasps: pybullet_data's 1000 procedurally generated `random_urdfs` (split once
into train and test by object id) and a few household models as a second test set.

The split is a fixed function of the ids (a seeded permutation), so it is the same on every machine and
needs no data file; `object_split()` returns it and the benchmark writes it next to its results.
Scales are chosen so that the smallest horizontal extent of every object fits the gripper's opening.
"""

from __future__ import annotations

import dataclasses
import os

import numpy as np

NUM_RANDOM_URDFS = 1000
TEST_COUNT = 100
SPLIT_SEED = 20240601
OBJECT_SETS = ("train", "test", "household")


@dataclasses.dataclass(frozen=True)
class ObjectModel:
    """A URDF (relative to pybullet_data) with the range of uniform scales to draw from, when the file's
    mass is not that of a table-top object of this size the mass to set (kg), and an id that names the
    object across scenes (random_urdfs: their number; household models: 1000 + their index)."""

    name: str
    urdf: str
    scale: tuple[float, float] = (1.0, 1.0)
    mass: float | None = None
    id: int = -1


# Random URDFs are unions of 3 cm cubes, 9-15 cm across at scale 1; 0.5-0.75 brings them to 4.5-11 cm.
RANDOM_SCALE = (0.5, 0.75)

HOUSEHOLD = tuple(ObjectModel(*fields, id=NUM_RANDOM_URDFS + i) for i, fields in enumerate((
    ("duck", "duck_vhacd.urdf", (0.6, 0.8)),
    ("teddy", "teddy_vhacd.urdf", (0.6, 0.8)),
    ("mug", "objects/mug.urdf", (0.55, 0.7), 0.2),  # the file's 1 kg is a full mug of twice this size
    ("lego", "lego/lego.urdf", (1.2, 1.6)),
    ("jenga", "jenga/jenga.urdf", (0.8, 1.0)),
    ("cube", "cube_small.urdf", (0.8, 1.2)),
    ("sphere", "sphere_small.urdf", (0.8, 1.0)),
    ("block", "block.urdf", (1.0, 1.2)),
    ("domino", "domino/domino.urdf", (1.2, 1.5)),
)))


def random_urdf(object_id: int) -> ObjectModel:
    if not 0 <= int(object_id) < NUM_RANDOM_URDFS:
        raise ValueError(f"random_urdfs object id must be in 0..{NUM_RANDOM_URDFS - 1}, got {object_id}")
    i = int(object_id)
    return ObjectModel(f"random_{i:03d}", f"random_urdfs/{i:03d}/{i:03d}.urdf", RANDOM_SCALE, id=i)


def object_split() -> dict[str, list[int]]:
    """{'train': 900 ids, 'test': 100 ids} of random_urdfs, sorted; fixed forever (seeded permutation)."""
    order = np.random.default_rng(SPLIT_SEED).permutation(NUM_RANDOM_URDFS)
    return {"train": sorted(int(i) for i in order[TEST_COUNT:]), "test": sorted(int(i) for i in order[:TEST_COUNT])}


def object_set(name: str) -> tuple[ObjectModel, ...]:
    """The models of set 'train', 'test' (random_urdfs by the split) or 'household'."""
    if name == "household":
        return HOUSEHOLD
    if name not in ("train", "test"):
        raise ValueError(f"object set must be one of {OBJECT_SETS}, got {name!r}")
    return tuple(random_urdf(i) for i in object_split()[name])


def data_path() -> str:
    """pybullet_data's folder (imports pybullet_data, which ships with pybullet)."""
    try:
        import pybullet_data
    except ImportError:
        raise ImportError("jaxgrasp.sim needs pybullet: pip install 'jaxgrasp[sim]' (or pip install pybullet)") \
            from None
    return pybullet_data.getDataPath()


def check_models(models) -> None:
    """Every model's URDF exists under pybullet_data (a FileNotFoundError names the first missing one)."""
    root = data_path()
    for m in models:
        if not os.path.isfile(os.path.join(root, m.urdf)):
            raise FileNotFoundError(f"{os.path.join(root, m.urdf)}: object {m.name!r} is not in this pybullet_data")
