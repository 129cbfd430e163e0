"""Synthetic table-top grasp data in the Cornell layout (no grasp data set can be downloaded here, so this
package makes one), one module per idea:

- `shapes`: the object families, each a footprint with a height profile (a table of builders);
- `labels`: geometric grasp labels (positives and negatives) from the footprints alone;
- `scenes`: one rendered scene, depth and RGB, with its labels (`render_scene`);
- `dataset`: samples written in the Cornell layout, cached with their metadata (`generate_dataset`);
- `config`: `SceneConfig`, everything that shapes a scene and its labels.

Everything a caller needs is importable from here: `generate_sample(seed, i)` is sample i of a data set, as
`generate_dataset` writes it.
"""

from jaxgrasp.data.synthetic.config import SceneConfig
from jaxgrasp.data.synthetic.dataset import (
    FIRST_NUMBER,
    GENERATOR_VERSION,
    METADATA_FILE,
    dataset_is_current,
    dataset_metadata,
    generate_dataset,
    generate_sample,
    sample_location,
    sample_rng,
)
from jaxgrasp.data.synthetic.labels import label_grasps
from jaxgrasp.data.synthetic.scenes import SyntheticScene, render_scene
from jaxgrasp.data.synthetic.shapes import FAMILIES

__all__ = [
    "FAMILIES", "FIRST_NUMBER", "GENERATOR_VERSION", "METADATA_FILE", "SceneConfig", "SyntheticScene",
    "dataset_is_current", "dataset_metadata", "generate_dataset", "generate_sample", "label_grasps",
    "render_scene", "sample_location", "sample_rng",
]
