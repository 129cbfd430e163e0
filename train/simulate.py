"""`python -m train.simulate` from a clone: a shim of jaxgrasp/commands/simulate.py, the command
`jaxgrasp simulate` of an install."""

from jaxgrasp.commands import run_as_train

run_as_train(__name__, "simulate")
