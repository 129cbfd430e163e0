"""`python -m train.inspect_data` from a clone: a shim of jaxgrasp/commands/inspect_data.py, the command
`jaxgrasp inspect-data` of an install."""

from jaxgrasp.commands import run_as_train

run_as_train(__name__, "inspect_data")
