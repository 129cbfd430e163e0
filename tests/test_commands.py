"""The commands inside the package (jaxgrasp/commands, the `jaxgrasp` console script; issue 30) and the clone's
train/*.py shims of them: every command is reachable both ways, and a shim imported is the command's module."""

import pathlib
import subprocess
import sys

from jaxgrasp import commands

REPO = pathlib.Path(__file__).resolve().parents[1]


def test_every_command_module_is_listed_and_every_shim_names_one():
    modules = {p.stem for p in (REPO / "jaxgrasp" / "commands").glob("*.py")} - {"__init__", "model_args"}
    assert modules == set(commands.COMMANDS)
    shims = {p.stem for p in (REPO / "train").glob("*.py")} - {"__init__"}
    assert shims == modules | {"model_args"}  # train.model_args: the flags' old home, a shim too
    for name in shims:
        text = (REPO / "train" / f"{name}.py").read_text()
        assert f'run_as_train(__name__, "{name}")' in text and len(text.splitlines()) <= 6, name


def test_an_imported_shim_is_the_commands_module():
    import jaxgrasp.commands.predict
    import train.predict
    from train import ros_bag

    assert train.predict is jaxgrasp.commands.predict and ros_bag.__name__ == "jaxgrasp.commands.ros_bag"


def test_the_console_script_lists_runs_and_refuses(capsys):
    assert commands.main([]) == 0
    listing = capsys.readouterr().out
    assert "usage: jaxgrasp COMMAND" in listing and "  ros-bag " in listing and "  import-torch " in listing
    assert commands.main(["nope"]) == 2
    assert "jaxgrasp: no command 'nope'" in capsys.readouterr().err
    assert commands.module_of("ros-bag") == commands.module_of("train.ros_bag") == "jaxgrasp.commands.ros_bag"
    assert commands.module_of("my.module") == "my.module"


def test_both_ways_in_run_the_command_under_its_own_name():
    script = "import sys; from jaxgrasp.commands import main; sys.exit(main(['export', '--help']))"
    by_script = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=REPO, timeout=120)
    by_module = subprocess.run([sys.executable, "-m", "train.export", "--help"], capture_output=True, text=True,
                               cwd=REPO, timeout=120)
    assert by_script.returncode == by_module.returncode == 0, by_script.stderr + by_module.stderr
    assert by_script.stdout.startswith("usage: jaxgrasp export ")
    assert by_module.stdout.startswith("usage: python -m train.export ")
    flags = [out.stdout[out.stdout.index("options:"):] for out in (by_script, by_module)]
    assert flags[0] == flags[1] and "--format {torch,torchscript,onnx}" in flags[0]  # the same command
