"""Label grasp rectangles on your own frames in the browser, starting from the model's proposals.

    python -m train.label DIR [--model pretrained:NAME | CKPT | EXPORT | none] [--port P] [--host H]
    python -m train.label                  # a demo folder of synthetic frames (checkpoints/label_demo)

DIR holds frames as `python -m train.live --save DIR` (or train.ros_bag --save) writes them: pcdNNNNr.png and
pcdNNNNd.tiff. The page (printed address; the browser opens where there is one) shows each frame in colour
or as colourised depth, draws the model's top grasps for you to accept (a) or reject (x), lets you draw a
grasp by dragging from jaw to jaw, adjust, move, rotate and delete it, give it an object id (number keys),
skip a frame, undo and redo; every change is saved at once, in the Cornell layout: pcdNNNNcpos.txt, cneg.txt
(the rejected proposals), cpos_ids.txt, which `python -m train.finetune --dataset cornell --dataset-path DIR`
trains on as it is. The page lists every shortcut.

--model defaults to the shipped model that fits the frames (RGB when they have colour, else depth); any
checkpoint folder or export works, and `none` labels without proposals. The server listens on 127.0.0.1
only, unless --host says otherwise.
"""

from __future__ import annotations

import argparse
import pathlib
import sys

DEMO_DIR = pathlib.Path("checkpoints/label_demo")


def parser() -> argparse.ArgumentParser:
    from jaxgrasp.commands import prog_name

    p = argparse.ArgumentParser(prog=prog_name("label"), description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("folder", nargs="?", default=None,
                   help=f"the frames' folder (default: a demo folder of 4 synthetic frames, {DEMO_DIR})")
    p.add_argument("--model", default=None,
                   help="pretrained:NAME, a checkpoint folder, an export file, or none (default: the shipped model "
                        "that fits the frames)")
    p.add_argument("--proposals", type=int, default=5, help="the model's grasps shown per frame (default: 5)")
    p.add_argument("--threshold", type=float, default=0.1,
                   help="quality floor of a proposal (default: %(default)s, below detection's: a poor proposal "
                        "costs one key to reject)")
    p.add_argument("--port", type=int, default=8765, help="port (default: %(default)s; 0: any free port)")
    p.add_argument("--host", default="127.0.0.1",
                   help="address to listen on (default: %(default)s, this machine only)")
    p.add_argument("--no-browser", action="store_true", help="do not open a browser")
    return p


def demo_folder(folder: pathlib.Path, count: int = 4) -> pathlib.Path:
    """A folder of `count` captured-looking synthetic frames (colour, depth, camera JSON), written once."""
    if folder.is_dir() and any(folder.glob("pcd*r.png")):
        return folder
    from jaxgrasp.camera_grasps import CameraFrame
    from jaxgrasp.capture import CaptureWriter
    from jaxgrasp.data.synthetic import generate_sample
    from jaxgrasp.robot import REALSENSE_D435_640X480

    writer = CaptureWriter(folder, every=1)
    for seed in range(count):
        scene = generate_sample(seed, 0, multi=True)
        writer.save(CameraFrame(depth=scene.depth, depth_scale=None, rgb=scene.rgb,
                                intrinsics=REALSENSE_D435_640X480))
    return folder


def build_proposer(spec: str | None, store, count: int, threshold: float):
    """The Proposer of a --model value, or None for `none`."""
    from jaxgrasp.label.proposals import Proposer, default_model, model_choice

    spec = spec or default_model(store.frames.values())
    if spec == "none":
        return None
    from jaxgrasp.commands.model_args import build_detector

    return Proposer(build_detector(model_choice(spec, threshold)), count)


def main(argv=None) -> int:
    args = parser().parse_args(argv)
    try:
        from jaxgrasp.label.server import allowed_hosts_for, create_app, loopback
        from jaxgrasp.label.store import FrameStore
    except ImportError as exc:
        print(f"label: error: {exc} (the labelling page needs Flask: pip install 'jaxgrasp[label]')", file=sys.stderr)
        return 2
    folder = pathlib.Path(args.folder) if args.folder else demo_folder(DEMO_DIR)
    if args.folder is None:
        print(f"no folder given: labelling the demo frames in {folder} (synthetic scenes of several objects)")
    try:
        store = FrameStore(folder)
        proposer = build_proposer(args.model, store, args.proposals, args.threshold)
    except (ValueError, OSError, ImportError) as exc:
        print(f"label: error: {exc}", file=sys.stderr)
        return 2
    from werkzeug.serving import make_server

    allowed: set[str] = set()  # filled once the port is known
    server = make_server(args.host, args.port, create_app(store, proposer, allowed_hosts=allowed), threaded=True)
    port = server.server_port
    allowed.update(allowed_hosts_for(args.host, port))
    url = f"http://{'127.0.0.1' if args.host in ('0.0.0.0', '::') else args.host}:{port}/"
    summary = store.summary()
    labelled = sum(f["state"] == "labelled" for f in summary)
    print(f"labelling {len(summary)} frames in {store.folder} ({labelled} labelled), proposals from "
          f"{proposer.source if proposer else 'no model'}")
    if not loopback(args.host):
        print(f"label: warning: listening on {args.host}: anyone who can reach this machine on port {port} can read "
              f"and change the labels in {store.folder}", file=sys.stderr)
    print(f"open {url}  (Ctrl-C stops; every change is already saved)", flush=True)
    if not args.no_browser:
        _open_browser(url)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.server_close()
    print(f"label: stopped; train on the labelled frames with python -m train.finetune --dataset cornell "
          f"--dataset-path {folder}")
    return 0


def _open_browser(url: str) -> None:
    import os
    import webbrowser

    if os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY") or sys.platform in ("darwin", "win32"):
        try:
            webbrowser.open(url)
        except webbrowser.Error:
            pass


if __name__ == "__main__":
    from jaxgrasp.errors import run_main  # user errors: one line, exit code 2 (--debug: traceback)

    run_main(main)
