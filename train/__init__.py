"""`python -m train.COMMAND` from a clone: shims of the commands in jaxgrasp/commands/ (the `jaxgrasp` console
script of an install). Nothing in jaxgrasp imports this package."""
