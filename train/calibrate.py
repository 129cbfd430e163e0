"""`python -m train.calibrate` from a clone: a shim of jaxgrasp/commands/calibrate.py, the command
`jaxgrasp calibrate` of an install."""

from jaxgrasp.commands import run_as_train

run_as_train(__name__, "calibrate")
