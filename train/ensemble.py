"""`python -m train.ensemble` from a clone: a shim of jaxgrasp/commands/ensemble.py, the command
`jaxgrasp ensemble` of an install."""

from jaxgrasp.commands import run_as_train

run_as_train(__name__, "ensemble")
