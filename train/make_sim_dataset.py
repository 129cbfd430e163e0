"""`python -m train.make_sim_dataset` from a clone: a shim of jaxgrasp/commands/make_sim_dataset.py, the command
`jaxgrasp make-sim-dataset` of an install."""

from jaxgrasp.commands import run_as_train

run_as_train(__name__, "make_sim_dataset")
