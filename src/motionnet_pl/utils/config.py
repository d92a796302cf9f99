"""Moved: this path works for one release with a DeprecationWarning; the code lives in
``motionnet_pl.config.resolvers``, ``motionnet_pl.config.tree``."""

from motionnet_pl.utils.moved import moved_names

__getattr__ = moved_names(
    __name__,
    {
        "TREE_ORDER": "motionnet_pl.config.tree",
        "config_tree": "motionnet_pl.config.tree",
        "flatten": "motionnet_pl.config.tree",
        "missing_values": "motionnet_pl.config.tree",
        "register_resolvers": "motionnet_pl.config.resolvers",
    },
)
