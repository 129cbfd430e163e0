"""The command-line programs, inside the package so that an installed wheel has them (no top-level `train`).

    jaxgrasp predict --pretrained cbam-aspp-squeezenet-cornell-rgb --rgb pcd0100r.png   # the console script
    python -m jaxgrasp.commands.predict ...                                                # the same, by module
    python -m train.predict ...                                                            # from a clone

Each command is one module here with `main(argv)` and an ``if __name__ == "__main__":`` block (which is
where a training command sets up the CPU before JAX starts). `main` below, the ``jaxgrasp`` console script,
runs that block as ``python -m`` would; the clone's ``train/*.py`` are shims that do the same
(`run_as_train`), so both ways in behave alike and the library itself never imports `train`.
"""

from __future__ import annotations

import importlib.util
import runpy
import sys

# name -> what it does (the modules of this package; `jaxgrasp --help` lists them)
COMMANDS = {
    "pretrain": "train a network (synthetic data by default; --recipe cornell-crops for the shipped RGB model)",
    "finetune": "small-sample transfer from a checkpoint",
    "evaluate": "score a checkpoint on a data set split",
    "predict": "detect grasps in one camera frame (JSON + PNG)",
    "live": "detect grasps live on a RealSense camera (or librealsense's software device)",
    "ros_bag": "detect grasps in a ROS 2 bag, write the grasps as a bag",
    "ensemble": "join checkpoints of one network (other seeds) into one ensemble checkpoint",
    "export": "export a checkpoint as torch / TorchScript / ONNX for a robot without JAX",
    "import_torch": "import the authors' PyTorch weights as a checkpoint",
    "calibrate": "hand-eye calibration (ChArUco images or synthetic poses)",
    "launch": "run a training command as N processes on this machine",
    "expand": "expand a data set with rotated and scaled copies",
    "inspect_data": "draw a data set's samples as PNG",
    "make_synthetic": "write a synthetic data set",
    "make_sim_dataset": "write a data set from simulated grasp trials",
    "simulate": "grasp trials in simulation (pybullet)",
    "cornell_depth": "write Cornell's point clouds as depth TIFFs",
    "label": "the labelling page (Flask, on the loopback address)",
}
PACKAGE = __name__


def available() -> dict[str, str]:
    """The commands whose module this install has."""
    return {k: v for k, v in COMMANDS.items() if importlib.util.find_spec(f"{PACKAGE}.{k}") is not None}


def module_of(name: str) -> str:
    """The module of a command name: 'predict', 'ros-bag', 'train.predict' and 'jaxgrasp.commands.predict' all
    give 'jaxgrasp.commands.predict'; anything else is returned unchanged (a module of the user's)."""
    short = name.removeprefix("train.").removeprefix(PACKAGE + ".").replace("-", "_")
    return f"{PACKAGE}.{short}" if short in COMMANDS else name


_started_as: dict[str, str] = {}  # module -> how run_module started it (runpy sets argv[0] to the file)


def prog_name(command: str) -> str:
    """What a command's usage line calls it: as it was started (``jaxgrasp predict``, ``python -m
    train.predict``), else the clone's ``python -m train.<command>`` (main() called from Python)."""
    return _started_as.get(f"{PACKAGE}.{command}", f"python -m train.{command}")


def run_module(module: str, argv: list[str], prog: str) -> None:
    """Run a command module as ``python -m module argv...`` does (its ``__main__`` block included)."""
    _started_as[module] = prog
    sys.argv = [prog, *argv]
    runpy.run_module(module, run_name="__main__", alter_sys=True)


def run_as_train(name: str, command: str) -> None:
    """What a clone's ``train/<command>.py`` does: run the command when it is ``__main__``; when imported
    (``from train import predict``), stand in for the command's module, so that its attributes are one."""
    if name == "__main__":
        run_module(f"{PACKAGE}.{command}", sys.argv[1:], f"python -m train.{command}")
    elif name.startswith("train."):
        sys.modules[name] = importlib.import_module(f"{PACKAGE}.{command}")


def usage() -> str:
    width = max(map(len, COMMANDS))
    lines = [f"  {k.replace('_', '-'):<{width}}  {v}" for k, v in available().items()]
    return ("usage: jaxgrasp COMMAND [ARGS...]   (jaxgrasp COMMAND --help for its flags)\n\ncommands:\n"
            + "\n".join(lines))


def main(argv: list[str] | None = None) -> int:
    """The ``jaxgrasp`` console script: ``jaxgrasp COMMAND ARGS...``."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(usage())
        return 0
    name, rest = argv[0].replace("_", "-"), argv[1:]
    if name.replace("-", "_") not in available():
        print(f"jaxgrasp: no command {argv[0]!r}\n\n{usage()}", file=sys.stderr)
        return 2
    run_module(module_of(name), rest, f"jaxgrasp {name}")
    return 0
