"""An Optuna sweeper for Hydra over current Optuna (``hydra/sweeper=optuna``).

Hydra's own hydra-optuna-sweeper pins optuna<3, whose SQL storage fails on the SQLAlchemy 2
that MLflow needs (README, "Dependencies"); this plugin is a small ask-and-tell loop instead.
Importing the package registers its config under ``hydra/sweeper`` (Hydra imports every module
below ``hydra_plugins`` when it looks for plugins).
"""

from hydra_plugins.motionnet_optuna.sweeper import OptunaSweeperConf, register

register()

__all__ = ["OptunaSweeperConf"]
