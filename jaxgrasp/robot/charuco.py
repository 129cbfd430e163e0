"""ChArUco boards for calibration from images: the `--board` spec, finding the board and its pose in a
camera image (OpenCV's aruco module), camera intrinsics files, and synthetic views of a board.

Board spec: `charuco:SQUARES_X,SQUARES_Y,SQUARE_M,MARKER_M,DICT[,legacy]`, e.g.
`charuco:7,5,0.03,0.022,DICT_5X5_100`: 7 x 5 chessboard squares of 30 mm with 22 mm ArUco markers from
`cv2.aruco.DICT_5X5_100` (the `DICT_` prefix may be left out). Measure the printed squares and markers:
a printer that scales the page scales every translation of the result. `legacy` selects the layout of
OpenCV before 4.6 (and of boards made by tools that copied it): it differs only for an even number of
rows, where the old boards start with a marker instead of a black square in the top-left corner.

Board frame (OpenCV's): origin at the outer corner of the top-left square of the printed board, x along
the SQUARES_X direction, y along SQUARES_Y (down the printed page), z = x cross y, into the board (away
from a camera that sees its face). Corners are the inner chessboard corners, id k at
((k mod (SQUARES_X - 1)) + 1, (k div (SQUARES_X - 1)) + 1) squares.

Pose of the board in an image (`detect_board`): `cv2.aruco.CharucoDetector.detectBoard` finds the markers
and interpolates the chessboard corners between them (sub-pixel); `board.matchImagePoints` pairs them
with their board coordinates; `cv2.solvePnP` (IPPE, the planar solver, then Levenberg-Marquardt
refinement) gives T_cam_board, which the hand-eye solvers take as the marker pose.
"""

from __future__ import annotations

import dataclasses
import pathlib

import cv2
import numpy as np

from jaxgrasp.robot.camera import CameraIntrinsics
from jaxgrasp.robot.files import read_json_file
from jaxgrasp.robot.transforms import make_transform

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
# Fewer corners than this, or all on one line, do not give a trustworthy board pose.
MIN_CORNERS = 6


class BoardNotFoundError(ValueError):
    """The board was not found (or not well enough for a pose) in one or more images; the message names them."""


def dictionary_names() -> list[str]:
    """The predefined ArUco dictionaries of this OpenCV (DICT_4X4_50, ..., DICT_APRILTAG_36H11), one name each
    (OpenCV also spells the AprilTag ones with a lower-case h; names match without regard to case)."""
    names = sorted(n for n in dir(cv2.aruco) if n.startswith("DICT_") and isinstance(getattr(cv2.aruco, n), int))
    return [n for i, n in enumerate(names) if n.lower() not in {m.lower() for m in names[:i]}]


@dataclasses.dataclass(frozen=True)
class BoardSpec:
    """A ChArUco board: squares along x and y, square and marker side in metres, ArUco dictionary name."""

    squares_x: int
    squares_y: int
    square_m: float
    marker_m: float
    dictionary: str = "DICT_5X5_100"
    legacy: bool = False

    def __post_init__(self):
        if self.squares_x < 2 or self.squares_y < 2 or self.squares_x * self.squares_y < 6:
            raise ValueError(f"board: need at least 2 squares per side and 6 in all, got {self.squares_x} x "
                             f"{self.squares_y}")
        if not 0 < self.marker_m < self.square_m:
            raise ValueError(f"board: the marker side must be positive and smaller than the square side, got "
                             f"marker {self.marker_m} m, square {self.square_m} m")
        if self.square_m > 1.0:
            raise ValueError(f"board: square side {self.square_m} m: sizes are in metres (30 mm is 0.03)")
        name = self.dictionary if self.dictionary.upper().startswith("DICT_") else "DICT_" + self.dictionary
        name = next((n for n in dictionary_names() if n.lower() == name.lower()), None)
        if name is None:
            raise ValueError(f"board: unknown ArUco dictionary {self.dictionary!r}; one of "
                             f"{', '.join(dictionary_names())}")
        object.__setattr__(self, "dictionary", name)
        markers = (self.squares_x * self.squares_y) // 2
        size = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name)).bytesList.shape[0]
        if markers > size:
            raise ValueError(f"board: {self.squares_x} x {self.squares_y} squares need {markers} markers, "
                             f"{name} has {size}")

    @classmethod
    def parse(cls, text: str) -> BoardSpec:
        """From `charuco:SQUARES_X,SQUARES_Y,SQUARE_M,MARKER_M,DICT[,legacy]` (module docstring)."""
        kind, _, rest = str(text).partition(":")
        if kind.strip().lower() != "charuco" or not rest:
            raise ValueError(f"--board {text!r}: expected charuco:SQUARES_X,SQUARES_Y,SQUARE_M,MARKER_M,DICT "
                             "(e.g. charuco:7,5,0.03,0.022,DICT_5X5_100)")
        fields = [f.strip() for f in rest.split(",")]
        legacy = len(fields) == 6 and fields[5].lower() == "legacy"
        if len(fields) != 5 and not legacy:
            raise ValueError(f"--board {text!r}: expected 5 fields after 'charuco:' (and optionally 'legacy'), "
                             f"got {len(fields)}")
        try:
            sx, sy, square, marker = int(fields[0]), int(fields[1]), float(fields[2]), float(fields[3])
        except ValueError:
            raise ValueError(f"--board {text!r}: SQUARES_X, SQUARES_Y are integers and SQUARE_M, MARKER_M "
                             "metres") from None
        return cls(sx, sy, square, marker, fields[4], legacy)

    def __str__(self) -> str:
        return (f"charuco:{self.squares_x},{self.squares_y},{self.square_m:g},{self.marker_m:g},{self.dictionary}"
                + (",legacy" if self.legacy else ""))

    def board(self):
        """The cv2.aruco.CharucoBoard."""
        d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        board = cv2.aruco.CharucoBoard((self.squares_x, self.squares_y), self.square_m, self.marker_m, d)
        board.setLegacyPattern(self.legacy)
        return board

    @property
    def size_m(self) -> tuple[float, float]:
        return self.squares_x * self.square_m, self.squares_y * self.square_m


@dataclasses.dataclass(frozen=True, eq=False)
class BoardDetection:
    """The board seen in one image: its pose T_cam_board, the corners used and their reprojection error."""

    T_cam_board: np.ndarray
    corners: int
    reprojection_px: float  # rms over the corners
    image_points: np.ndarray  # (N, 2) corner pixels
    ids: np.ndarray  # (N,) corner ids

    def summary(self) -> dict:
        return {"corners": self.corners, "reprojection_rms_px": self.reprojection_px,
                "T_cam_board": self.T_cam_board.tolist()}


def read_intrinsics(path) -> tuple[CameraIntrinsics, np.ndarray]:
    """(CameraIntrinsics, distortion coefficients) from a JSON file in one of these forms:

      {"fx": .., "fy": .., "cx": .., "cy": .., "width": .., "height": .., "distortion": [k1, k2, p1, p2, k3]}
      {"K": [9 numbers or 3x3], "D": [...], "width": .., "height": ..}       (sensor_msgs/CameraInfo; k/d too)
      {"camera_matrix": 3x3 or {"data": [9]}, "dist_coeffs" or "distortion_coefficients": [...] or {"data": [...]}}

    (the last is what OpenCV samples and ROS camera_calibration write). Distortion defaults to none.
    """
    path, data = read_json_file(path, "intrinsics file")
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a JSON object with fx/fy/cx/cy, K or camera_matrix")

    def get(*keys):
        for k in keys:
            if k in data:
                v = data[k]
                return v["data"] if isinstance(v, dict) and "data" in v else v
        return None

    width, height = get("width", "image_width"), get("height", "image_height")
    try:
        if all(k in data for k in ("fx", "fy", "cx", "cy")):
            K = CameraIntrinsics(data["fx"], data["fy"], data["cx"], data["cy"], width, height)
        elif get("K", "k", "camera_matrix") is not None:
            K = CameraIntrinsics.from_matrix(get("K", "k", "camera_matrix"), width, height)
        else:
            raise ValueError(f"found none of fx/fy/cx/cy, K, camera_matrix (keys: {sorted(data)})")
        dist = get("distortion", "D", "d", "dist_coeffs", "distortion_coefficients")
        dist = np.zeros(5) if dist is None else np.asarray(dist, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{path}: {exc}") from None
    if dist.size not in (4, 5, 8, 12, 14) or not np.all(np.isfinite(dist)):
        raise ValueError(f"{path}: distortion must be 4, 5, 8, 12 or 14 finite numbers (OpenCV's order), got "
                         f"{dist.tolist()}")
    return K, dist


def detect_board(image, spec: BoardSpec, intrinsics: CameraIntrinsics, distortion=None, *,
                 name: str = "image", min_corners: int = MIN_CORNERS) -> BoardDetection:
    """The board's pose in one image (grey or BGR, uint8), or BoardNotFoundError naming `name` and why."""
    image = np.asarray(image)
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY if image.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)
    if image.dtype != np.uint8:
        raise BoardNotFoundError(f"{name}: expected an 8-bit image, got {image.dtype}")
    if intrinsics.width and intrinsics.height and image.shape[::-1] != (intrinsics.width, intrinsics.height):
        raise BoardNotFoundError(f"{name}: the image is {image.shape[1]}x{image.shape[0]} but the intrinsics are "
                                 f"for {intrinsics.width}x{intrinsics.height}")
    board = spec.board()
    K = intrinsics.matrix
    dist = np.zeros(5) if distortion is None else np.asarray(distortion, dtype=np.float64)
    params = cv2.aruco.CharucoParameters()
    params.cameraMatrix, params.distCoeffs = K, dist
    detector = cv2.aruco.CharucoDetector(board, params)
    corners, ids, markers, marker_ids = detector.detectBoard(image)
    n_markers = 0 if marker_ids is None else len(marker_ids)
    if n_markers == 0:
        raise BoardNotFoundError(f"{name}: no ArUco marker of {spec.dictionary} found (is the board in view, in "
                                 f"focus and lit, and is --board's dictionary the printed one?)")
    n = 0 if ids is None else len(ids)
    if n < min_corners:
        raise BoardNotFoundError(f"{name}: {n_markers} markers but only {n} chessboard corners found (need "
                                 f"{min_corners}); check --board's squares ({spec.squares_x} x {spec.squares_y}), "
                                 "and 'legacy' for boards from OpenCV before 4.6")
    if board.checkCharucoCornersCollinear(ids):
        raise BoardNotFoundError(f"{name}: the {n} corners found lie on one line: no board pose from them")
    obj, img = board.matchImagePoints(corners, ids)
    obj, img = obj.reshape(-1, 3).astype(np.float64), img.reshape(-1, 2).astype(np.float64)
    ok, rvec, tvec = cv2.solvePnP(obj, img, K, dist, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        raise BoardNotFoundError(f"{name}: solvePnP found no board pose from {n} corners")
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, K, dist, rvec, tvec)
    projected, _ = cv2.projectPoints(obj, rvec, tvec, K, dist)
    rms = float(np.sqrt(np.mean(np.sum((projected.reshape(-1, 2) - img) ** 2, axis=1))))
    T = make_transform(cv2.Rodrigues(rvec)[0], tvec.reshape(3))
    if T[2, 3] <= 0:
        raise BoardNotFoundError(f"{name}: the board pose found is behind the camera (z = {T[2, 3]:.3f} m)")
    return BoardDetection(T, n, rms, img, ids.reshape(-1).astype(np.int64))


def read_image(path) -> np.ndarray:
    """An image file as 8-bit grey (16-bit images are scaled down); errors name the file."""
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise BoardNotFoundError(f"{path}: not an image OpenCV can read")
    if image.dtype == np.uint16:
        image = (image / 257.0).round().astype(np.uint8)
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY if image.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)
    return image


def list_images(folder) -> list[pathlib.Path]:
    """The image files directly in `folder`, sorted by name."""
    folder = pathlib.Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"--images {folder}: no such folder")
    return sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file())


# ------------------------------------------------------------------------------------------- rendering


def board_image(spec: BoardSpec, pixels_per_metre: float = 4000.0) -> tuple[np.ndarray, float]:
    """OpenCV's own drawing of the board (`generateImage`, no margin) and its exact pixels per metre."""
    w, h = spec.size_m
    size = (int(round(w * pixels_per_metre)), int(round(h * pixels_per_metre)))
    ppm = size[0] / w
    if abs(size[1] / h - ppm) > 1e-9 * ppm:
        raise ValueError(f"board image {size} is not square-pixelled for a {w} x {h} m board; pick another scale")
    return spec.board().generateImage(size, marginSize=0, borderBits=1), ppm


def render_view(spec: BoardSpec, intrinsics: CameraIntrinsics, T_cam_board, size=(640, 480), *,
                supersample: int = 3, blur_px: float = 0.5, noise: float = 1.5, background: int = 200,
                rng: np.random.Generator | None = None, pixels_per_metre: float = 4000.0) -> np.ndarray:
    """A synthetic 8-bit grey camera image of the board at pose T_cam_board (pinhole, no distortion).

    The board plane maps into the image by the homography H = K [r1 r2 t] S, S taking the board image's
    pixel centres to board metres; the warp runs at `supersample` times the resolution and is averaged down
    (area), then blurred (Gaussian, `blur_px`) and given Gaussian noise of `noise` grey levels: roughly a
    focused webcam. Pixel centres are integers, as in OpenCV. The board's face must look at the camera.
    """
    T = np.asarray(T_cam_board, dtype=np.float64)
    art, ppm = board_image(spec, pixels_per_metre)
    S = np.array([[1.0 / ppm, 0.0, 0.5 / ppm], [0.0, 1.0 / ppm, 0.5 / ppm], [0.0, 0.0, 1.0]])
    H = intrinsics.matrix @ np.column_stack([T[:3, 0], T[:3, 1], T[:3, 3]]) @ S
    s = int(supersample)
    up = np.array([[s, 0.0, (s - 1) / 2.0], [0.0, s, (s - 1) / 2.0], [0.0, 0.0, 1.0]])  # small px -> big px
    big = cv2.warpPerspective(art, up @ H, (size[0] * s, size[1] * s), flags=cv2.INTER_LINEAR,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=background)
    image = cv2.resize(big, size, interpolation=cv2.INTER_AREA).astype(np.float64)
    if blur_px > 0:
        image = cv2.GaussianBlur(image, (0, 0), blur_px)
    if noise > 0:
        image = image + (rng or np.random.default_rng(0)).normal(0.0, noise, image.shape)
    return np.clip(np.round(image), 0, 255).astype(np.uint8)
