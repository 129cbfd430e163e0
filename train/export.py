"""`python -m train.export` from a clone: a shim of jaxgrasp/commands/export.py, the command
`jaxgrasp export` of an install."""

from jaxgrasp.commands import run_as_train

run_as_train(__name__, "export")
