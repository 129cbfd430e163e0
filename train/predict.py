"""`python -m train.predict` from a clone: a shim of jaxgrasp/commands/predict.py, the command
`jaxgrasp predict` of an install."""

from jaxgrasp.commands import run_as_train

run_as_train(__name__, "predict")
