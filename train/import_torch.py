"""`python -m train.import_torch` from a clone: a shim of jaxgrasp/commands/import_torch.py, the command
`jaxgrasp import-torch` of an install."""

from jaxgrasp.commands import run_as_train

run_as_train(__name__, "import_torch")
