"""Training: the state pytree, the jit train/eval steps, the one loop (`loop.fit`), evaluation and logs."""
