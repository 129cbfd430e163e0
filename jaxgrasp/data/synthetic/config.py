"""`SceneConfig`: everything that shapes a synthetic scene and its labels (stored in the data set's metadata.json,
so that a cache can tell when it is stale)."""

from __future__ import annotations

import dataclasses

from jaxgrasp.data.synthetic.shapes import FAMILIES


@dataclasses.dataclass(frozen=True)
class SceneConfig:
    """Everything that shapes a scene and its labels; stored in metadata.json so a cache can tell staleness.

    Lengths in pixels at 640x480 unless named _m (metres). With the default focal length a pixel is about
    1.1 mm on the table, so the default objects are 2-15 cm across.
    """

    image_height: int = 480
    image_width: int = 640
    table_depth_m: tuple[float, float] = (0.60, 0.70)
    table_tilt_deg: float = 4.0  # largest tilt of the table plane
    focal_px: float = 575.0  # Kinect-like; metres per pixel = depth / focal (used for curved profiles)
    depth_noise_m: tuple[float, float] = (0.0005, 0.0015)  # per-image range of the per-pixel noise sigma
    depth_bump_m: float = 0.0008  # low-frequency depth error (sigma)
    depth_quantum_m: float = 0.001  # depth is rounded to this step like a Kinect at 0.65 m (0: off); shrinks the TIFF
    families: tuple[str, ...] = FAMILIES
    single_offset_px: float = 100.0  # single mode: object centre within this of the image centre
    central_region_px: int = 300  # objects are kept inside the central region of this size when they fit
    multi_objects: tuple[int, int] = (3, 6)
    multi_size_scale: float = 0.8  # objects are smaller in multi mode so that several fit the region
    min_gap_px: int = 6  # multi mode: free space between object footprints
    jaw_px: float = 20.0  # jaw size of every rectangle
    max_opening_px: float = 100.0  # widest object extent a grasp may span
    min_chord_px: float = 8.0
    margin_px: float = 16.0  # opening width = object extent + margin
    finger_px: float = 4.0  # finger thickness that must fit beside the object
    antipodal_tol_deg: float = 20.0  # largest angle between the two contact faces
    square_tol_deg: float = 6.0  # largest tilt of the contact faces from the jaw, after refinement
    contact_residual_px: float = 2.5  # largest deviation of a contact face from a straight line
    grasps_per_object: int = 16
    negatives_per_object: int = 6
    grasp_spacing_px: float = 7.0  # kept grasps differ by at least this (30 degrees count as 10 px)

    def __post_init__(self):
        unknown = sorted(set(self.families) - set(FAMILIES))
        if unknown or not self.families:
            raise ValueError(f"SceneConfig.families: unknown or empty {unknown or self.families}; "
                             f"expected a non-empty subset of {FAMILIES}")
        lo, hi = self.multi_objects
        if not 1 <= lo <= hi:
            raise ValueError(f"SceneConfig.multi_objects: expected 1 <= min <= max, got {self.multi_objects}")

    def to_dict(self) -> dict:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()}
