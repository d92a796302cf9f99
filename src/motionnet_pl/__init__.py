"""motionnet-pl: MotionNet (Wu, Chen, Metaxas, CVPR 2020) on Lightning, Hydra and MLflow."""

from motionnet_pl.utils import moved as _moved

__version__ = "0.1.0"

_moved.install()  # old module paths (before the redesign) for one release
