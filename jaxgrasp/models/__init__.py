"""Grasp networks in Flax linen: registry, layers, param counts and losses (never imports torch).

    model = jaxgrasp.models.build('cbam-squeezenet', in_channels=1)
    variables = jaxgrasp.models.init_variables(model, jax.random.key(0))  # any input size
    maps = model.apply(variables, x, train=False)          # dict of (B,H,W,1) maps
    maps, updates = model.apply(variables, x, train=True, mutable=['batch_stats'])
    network = jaxgrasp.models.describe(model)              # {'name', 'options'}: build(**network) rebuilds it
"""

from jaxgrasp.models.ensemble import GraspEnsemble, members_of, stack_members
from jaxgrasp.models.fold import fold_batchnorm
from jaxgrasp.models.layers import ASPP, CBAM, ConvBN, Fire, nearest_indices, upsample_nearest
from jaxgrasp.models.params import ParamRow, ParamTable, count_params, module_calls, param_table
from jaxgrasp.models.registry import (
    NETWORKS,
    abstract_variables,
    build,
    build_network,
    describe,
    init_variables,
    random_variables,
)
from jaxgrasp.models.squeezenet import CONV10_FEATURES, NUM_ANGLE_CLASSES, GraspSqueezeNet, output_names

__all__ = [
    "ASPP", "CBAM", "CONV10_FEATURES", "ConvBN", "Fire", "GraspEnsemble", "GraspSqueezeNet", "NETWORKS",
    "NUM_ANGLE_CLASSES", "ParamRow",
    "ParamTable",
    "abstract_variables", "build", "build_network", "count_params", "describe", "fold_batchnorm", "init_variables",
    "members_of", "module_calls", "stack_members",
    "nearest_indices", "output_names", "param_table", "random_variables", "upsample_nearest",
]
