"""`python -m train.finetune` from a clone: a shim of jaxgrasp/commands/finetune.py, the command
`jaxgrasp finetune` of an install."""

from jaxgrasp.commands import run_as_train

run_as_train(__name__, "finetune")
