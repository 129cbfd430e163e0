"""`python -m train.label` from a clone: a shim of jaxgrasp/commands/label.py, the command `jaxgrasp label` of an
install."""

from jaxgrasp.commands import run_as_train

run_as_train(__name__, "label")
