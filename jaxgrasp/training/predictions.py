"""What `train.evaluate` writes besides its numbers: the predicted grasps in the pixels of the data set's own
images (GG-CNN's and GR-ConvNet's `--jacquard-output`), and the figure on screen (`--vis`).

Evaluation decodes grasps in network-input pixels (a crop of the frame resized to --input-size); the
Jacquard benchmark wants them in the frame the labels use (1024 x 1024 for Jacquard). `grasps_in_frame`
undoes the one matrix of `jaxgrasp.data.transforms.sample_matrix` (without augmentation: evaluation has
none), so the written grasps are in the same pixels as the data set's `_grasps.txt` files; GG-CNN gets
there with `scale=1024 / 300` because its Jacquard input is the whole frame resized to 300.

Jacquard output, as GG-CNN's `eval_ggcnn.py` and GR-ConvNet's `evaluate.py` write it (their
`Grasp.to_jacquard`): one text file, two lines per image, the image's Jacquard name (`N_<id>`, the grasp
file's name without `_grasps.txt`) and its best grasp as `x;y;theta;w;h` (pixels of the original image;
theta in degrees, with the Jacquard sign; w the opening width, h the jaw size; two decimals). A folder
instead of a file gets one `<name>.txt` per image (the data set's relative name, so Jacquard's
`<id>/N_<id>`), holding the same line, readable by `jaxgrasp.data.jacquard.read_jacquard_grasps`.
Only scored images (those with ground truth) are written, like the other evaluation outputs, and only
those with a grasp: where no quality peak passes the decoder's threshold (0.2) there is none, and, as in
GG-CNN's and GR-ConvNet's output, no lines.
"""

from __future__ import annotations

import os
import pathlib
import sys

import numpy as np

from jaxgrasp.data.jacquard import jacquard_line, write_jacquard_grasps
from jaxgrasp.data.transforms import crop_centre, frame_shape_of, sample_matrix, warp_points
from jaxgrasp.grasp import Grasp


def input_matrix(reader, index: int, config) -> np.ndarray:
    """The 3x3 frame -> network-input pixel map evaluation used for sample `index` (a TrainConfig's
    input size, crop size, crop policy and channels; no augmentation)."""
    from jaxgrasp.data.config import PipelineConfig

    pc = PipelineConfig.from_train(config)
    sample = reader[index]
    crop_size = pc.crop_size or pc.input_size
    rects = np.asarray(sample.rectangles, dtype=np.float64).reshape(-1, 4, 2)
    centre = crop_centre(frame_shape_of(sample, pc), crop_size, rects, pc.crop)
    return sample_matrix(centre, crop_size, pc.input_size)


def grasps_in_frame(grasps, matrix) -> list[Grasp]:
    """Grasps decoded in input pixels, carried into the frame by the inverse of `matrix` (frame -> input);
    quality is kept."""
    inverse = np.linalg.inv(np.asarray(matrix, dtype=np.float64))
    return [Grasp.from_rectangle(warp_points(g.to_rectangle()[None], inverse)[0], quality=g.quality)
            for g in grasps]


def jacquard_name(name: str) -> str:
    """The name GR-ConvNet's `get_jname` gives a view: the file name's stem, `N_<id>` for Jacquard."""
    return name.replace(os.sep, "/").rsplit("/", 1)[-1]


def write_jacquard_output(path, reader, records: list[dict], config) -> pathlib.Path:
    """Write each scored image's best grasp in Jacquard form (module docstring) to `path`: one file, or,
    when `path` is a folder (exists as one, or ends with a path separator), one file per image."""
    text = os.fspath(path)
    folder = os.path.isdir(text) or text.endswith(("/", os.sep))
    path = pathlib.Path(text)
    rows = []
    for record in records:
        if not record["grasps"]:
            continue
        index = record["index"]
        best = grasps_in_frame(record["grasps"][:1], input_matrix(reader, index, config))
        rows.append((reader.names[index], best))
    if folder:
        path.mkdir(parents=True, exist_ok=True)
        for name, best in rows:
            out = path / f"{name}.txt"
            out.parent.mkdir(parents=True, exist_ok=True)
            write_jacquard_grasps(out, best)
    else:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text("".join(f"{jacquard_name(name)}\n{jacquard_line(best[0])}\n" for name, best in rows))
    return path


def has_display() -> bool:
    """Whether a window can open here: always on Windows and macOS, with $DISPLAY or $WAYLAND_DISPLAY on others."""
    return sys.platform in ("win32", "darwin") or bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


INTERACTIVE_BACKENDS = ("MacOSX", "QtAgg", "GTK4Agg", "GTK3Agg", "TkAgg", "WXAgg")


def show_figure(path, say=print) -> bool:
    """Show the PNG at `path` in a window (matplotlib's first interactive backend that loads, else OpenCV's
    highgui) and wait for it to close; where there is no display or no GUI toolkit, say where the PNG is.
    Returns whether a window was shown."""
    path = pathlib.Path(path)
    if not has_display():
        say(f"--vis: no display here ($DISPLAY is not set), so no window: the figure is {path}")
        return False
    import matplotlib.pyplot as plt

    previous = plt.get_backend()
    for backend in INTERACTIVE_BACKENDS:
        try:
            plt.switch_backend(backend)
        except (ImportError, RuntimeError, ValueError):
            continue
        try:
            image = plt.imread(path)
            fig = plt.figure(path.name, figsize=(image.shape[1] / 100, image.shape[0] / 100))
            fig.figimage(image)
            say(f"--vis: showing {path} (close the window to go on)")
            plt.show(block=True)
            return True
        finally:
            plt.switch_backend(previous)
    import cv2

    try:
        cv2.imshow(path.name, cv2.imread(str(path)))
        say(f"--vis: showing {path} (press a key in the window to go on)")
        cv2.waitKey(0)
        cv2.destroyAllWindows()
        return True
    except cv2.error:
        say(f"--vis: no GUI toolkit for a window (no Tk/Qt/GTK for matplotlib, and opencv-python-headless has "
            f"none): the figure is {path}")
        return False
