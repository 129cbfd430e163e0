"""`python -m train.live` from a clone: a shim of jaxgrasp/commands/live.py, the command
`jaxgrasp live` of an install."""

from jaxgrasp.commands import run_as_train

run_as_train(__name__, "live")
