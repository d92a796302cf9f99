"""motionnet-pl's Hydra SearchPathPlugin (``hydra_plugins`` is a namespace package)."""
