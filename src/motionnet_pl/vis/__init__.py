"""Pictures: BEV drawing (``vis.bev``) and the ``motionnet-vis`` tool (``vis.cli``).

The names of the old module ``motionnet_pl.vis`` are served for one release, with a
DeprecationWarning (``utils/moved.py``)."""

from motionnet_pl.utils.moved import moved_names

__getattr__ = moved_names(__name__)
