"""`python -m train.ros_bag` from a clone: a shim of jaxgrasp/commands/ros_bag.py, the command
`jaxgrasp ros-bag` of an install."""

from jaxgrasp.commands import run_as_train

run_as_train(__name__, "ros_bag")
