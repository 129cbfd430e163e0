"""`python -m train.launch` from a clone: a shim of jaxgrasp/commands/launch.py, the command
`jaxgrasp launch` of an install."""

from jaxgrasp.commands import run_as_train

run_as_train(__name__, "launch")
