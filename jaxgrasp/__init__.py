"""jaxgrasp: planar grasp detection in JAX/Flax.

Subpackages import lazily so that `import jaxgrasp` stays cheap and never pulls in torch.
"""

__version__ = "0.1.0"
