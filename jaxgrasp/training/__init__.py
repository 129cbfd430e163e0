"""Training: the state pytree and mesh (`state`), the jit train/eval steps (`step`), the optimiser (`optim`), the
one loop (`loop.fit`), evaluation and logs."""
