"""motionnet-pl: MotionNet (Wu, Chen, Metaxas, CVPR 2020) on Lightning, Hydra and MLflow."""

__version__ = "0.1.0"
