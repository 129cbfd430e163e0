"""Score a checkpoint: `python -m train.evaluate --ckpt checkpoints/cornell.ckpt`.

Prints top-1 / top-k rectangle-metric accuracy and images per second on the run's validation split (or on
any data set given with --dataset/--dataset-path), and writes a PNG of predicted (red) and true (green)
grasps with the quality, angle and width maps. Add --json FILE for the numbers.

GG-CNN's eval_ggcnn.py and GR-ConvNet's evaluate.py command lines run as they are: --network PATH is
--ckpt, --n-grasps is --top-k, --split 0.9 is the training fraction (the rest is scored), --use-depth 1
--use-rgb 0, --ds-rotate, --iou-threshold, --iou-eval (always on here; prints their "IOU Results" line too),
--jacquard-output (their Jacquard benchmark file, see jaxgrasp.training.predictions) and --vis (a window
where there is a display, else the PNG's path).
"""

from __future__ import annotations

import argparse
import json
import pathlib

from jaxgrasp.commands import prog_name
from jaxgrasp.training.config import BoolFlag

SPLITS = ("train", "val", "test", "all")


def split_arg(text: str):
    """train | val | test | all, or a training fraction in (0, 1) (GG-CNN's --split 0.9: score the remaining 10%)."""
    if text in SPLITS:
        return text
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected train, val, test, all or a training fraction in (0, 1), got {text!r}") from None
    if not 0.0 < value < 1.0:
        raise argparse.ArgumentTypeError(f"a training fraction must be in (0, 1), got {text}")
    return value


def output_folder(out, json_file, ckpt) -> pathlib.Path:
    """Where the PNG goes: --out, else beside --json, else beside the checkpoint directory; a shipped model's
    in ./NAME.evaluate (its package folder may not be writable, and a repository root should not fill up)."""
    from jaxgrasp.pretrained import name_of

    if out:
        folder = pathlib.Path(out)
    elif json_file:
        folder = pathlib.Path(json_file).absolute().parent
    elif name_of(ckpt) is not None:
        folder = pathlib.Path(f"{name_of(ckpt)}.evaluate")
    else:
        folder = pathlib.Path(ckpt).absolute().parent
    folder = folder.absolute()
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def main(argv=None):
    parser = argparse.ArgumentParser(prog=prog_name("evaluate"), description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--ckpt", "--network", dest="ckpt", default="checkpoints/cornell.ckpt",
                        help="checkpoint directory, or pretrained:NAME for a model shipped with the package "
                             "(--network: GG-CNN's name for it) (default: %(default)s)")
    parser.add_argument("--step", default="best", help="best (default), latest or a step number")
    parser.add_argument("--split", type=split_arg, default="val",
                        help="split of the run's data to score: train, val, test (of a 3-way --split-file) or all; "
                             "or a training fraction such as 0.9 (GG-CNN's): the validation part of a split with "
                             "that fraction is scored, also on "
                             "another data set (default: val)")
    parser.add_argument("--dataset", default=None, help="score another data set: cornell, jacquard, cornell-crops")
    parser.add_argument("--dataset-path", default=None, help="its folder (every sample is scored, unless "
                                                             "--split-file or a fraction --split names a part)")
    parser.add_argument("--split-file", default=None, help="a split JSON to take --split from (also for "
                                                           "--dataset-path's data)")
    parser.add_argument("--batch-size", type=int, default=None, help="evaluation batch size (default: the run's)")
    parser.add_argument("--top-k", "--n-grasps", dest="top_k", type=int, default=None,
                        help="k of the top-k accuracy: grasps decoded per image (--n-grasps: GG-CNN's name) "
                             "(default: the run's)")
    parser.add_argument("--iou-threshold", type=float, default=None,
                        help="IoU a grasp must exceed against a true rectangle (default: the run's, 0.25)")
    parser.add_argument("--iou-eval", action="store_true",
                        help="accepted for GG-CNN command lines: the rectangle metric is always computed; also "
                             "prints GG-CNN's 'IOU Results: correct/total = accuracy' line (top --n-grasps)")
    parser.add_argument("--jacquard-output", nargs="?", const="", default=None, metavar="PATH",
                        help="write each scored image's best grasp in the frame's pixels for the Jacquard "
                             "benchmark (GG-CNN's format: name line, x;y;theta;w;h line); PATH a file, or a folder "
                             "for one <name>.txt per image (default PATH: <out>/<ckpt name>.jacquard_output.txt)")
    parser.add_argument("--flip-average", action="store_true",
                        help="decode the average of each image's maps and its mirror image's (two forward passes; "
                             "better placed grasps on the real crops, docs/real-crops.md)")
    parser.add_argument("--vis", action="store_true",
                        help="show the figure in a window where there is a display (else say where the PNG is)")
    data = parser.add_argument_group("data options (default: the run's)")
    data.add_argument("--use-depth", action=BoolFlag, default=None, help="feed the depth channel (1/0)")
    data.add_argument("--use-rgb", action=BoolFlag, default=None, help="feed the RGB channels (1/0)")
    data.add_argument("--ds-rotate", type=float, default=None, help="shift the split's start by this fraction")
    data.add_argument("--num-workers", type=int, default=None, help="grain worker processes")
    data.add_argument("--augment", action="store_true",
                      help="GG-CNN's augmented evaluation: not supported (an error); evaluation here is unaugmented")
    parser.add_argument("--cpu", action="store_true", help="run on the CPU even where an accelerator is present")
    parser.add_argument("--crop", default=None, help="centre or label-centre (GG-CNN's, leaks label position)")
    parser.add_argument("--out", default=None,
                        help="output folder of the PNG and --jacquard-output's default file (default: the --json "
                             "file's folder, else the checkpoint's; for a shipped model ./NAME.evaluate)")
    parser.add_argument("--figure", default=None, help="PNG to write (default: <out>/<ckpt name>.eval.png)")
    parser.add_argument("--figure-samples", type=int, default=6, help="samples drawn in the PNG")
    parser.add_argument("--json", default=None, help="also write the metrics to this JSON file")
    args = parser.parse_args(argv)
    if args.augment:
        parser.error("--augment: train.evaluate scores unaugmented inputs only (GG-CNN's --augment randomly "
                     "rotates and zooms the test images); leave it out")
    if args.cpu:
        import jax

        jax.config.update("jax_platforms", "cpu")
    from jaxgrasp.checkpoint import resolve
    from jaxgrasp.pretrained import output_stem
    from jaxgrasp.training.checkpoint_eval import evaluate_checkpoint, summary_line

    ckpt = resolve(args.ckpt)
    def beside(suffix):  # a default output file: made only when one is needed
        return (output_folder(args.out, args.json, args.ckpt) / output_stem(args.ckpt).name).with_suffix(suffix)

    figure = pathlib.Path(args.figure).absolute() if args.figure else beside(".eval.png")
    fraction = args.split if isinstance(args.split, float) else None
    jacquard = args.jacquard_output
    if jacquard == "":
        jacquard = beside(".jacquard_output.txt")
    metrics = evaluate_checkpoint(ckpt, step=args.step, split="val" if fraction else args.split, figure=figure,
                                  figure_samples=args.figure_samples, fraction=fraction, jacquard_output=jacquard,
                                  flip_average=args.flip_average,
                                  dataset=args.dataset, dataset_path=args.dataset_path, split_file=args.split_file,
                                  batch_size=args.batch_size, top_k=args.top_k, crop=args.crop, progress=False,
                                  iou_threshold=args.iou_threshold, use_depth=args.use_depth, use_rgb=args.use_rgb,
                                  ds_rotate=args.ds_rotate, num_workers=args.num_workers)
    top_k = args.top_k or next(int(k[7:-9]) for k in metrics if k.startswith("val_top") and k.endswith("_accuracy"))
    print(summary_line(metrics, top_k))
    if args.iou_eval:
        total = metrics["val_images"]
        correct = round(metrics[f"val_top{top_k}_accuracy"] * total)
        print(f"IOU Results: {correct}/{total} = {correct / total:f} (top-{top_k}, IoU > {metrics['iou_threshold']})")
    if "jacquard_output" in metrics:
        print(f"Jacquard output saved to {metrics['jacquard_output']}")
    print(f"figure: {metrics['figure']}")
    if args.vis:
        from jaxgrasp.training.predictions import show_figure

        show_figure(metrics["figure"])
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(metrics, indent=1))
        print(f"metrics: {args.json}")
    return metrics


if __name__ == "__main__":
    from jaxgrasp.errors import run_main  # user errors: one line, exit code 2 (--debug: traceback)

    run_main(main)
