"""Checkpoints: one loader for ours and the authors' (``checkpoints.loader``), the authors'
format (``checkpoints.official``).

The names of the old module ``motionnet_pl.checkpoints`` are served for one release, with a
DeprecationWarning (``utils/moved.py``)."""

from motionnet_pl.utils.moved import moved_names

__getattr__ = moved_names(__name__)
