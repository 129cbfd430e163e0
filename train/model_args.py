"""`python -m train.model_args` from a clone: a shim of jaxgrasp/commands/model_args.py, the command
`jaxgrasp model-args` of an install."""

from jaxgrasp.commands import run_as_train

run_as_train(__name__, "model_args")
