"""`python -m train.make_synthetic` from a clone: a shim of jaxgrasp/commands/make_synthetic.py, the command
`jaxgrasp make-synthetic` of an install."""

from jaxgrasp.commands import run_as_train

run_as_train(__name__, "make_synthetic")
