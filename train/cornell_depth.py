"""`python -m train.cornell_depth` from a clone: a shim of jaxgrasp/commands/cornell_depth.py, the command
`jaxgrasp cornell-depth` of an install."""

from jaxgrasp.commands import run_as_train

run_as_train(__name__, "cornell_depth")
