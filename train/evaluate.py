"""`python -m train.evaluate` from a clone: a shim of jaxgrasp/commands/evaluate.py, the command
`jaxgrasp evaluate` of an install."""

from jaxgrasp.commands import run_as_train

run_as_train(__name__, "evaluate")
