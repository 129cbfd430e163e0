"""`python -m train.pretrain` from a clone: a shim of jaxgrasp/commands/pretrain.py, the command
`jaxgrasp pretrain` of an install."""

from jaxgrasp.commands import run_as_train

run_as_train(__name__, "pretrain")
