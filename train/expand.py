"""`python -m train.expand` from a clone: a shim of jaxgrasp/commands/expand.py, the command
`jaxgrasp expand` of an install."""

from jaxgrasp.commands import run_as_train

run_as_train(__name__, "expand")
