"""Moved in the redesign: this path serves its old names for one release, with a
DeprecationWarning naming each one's new home (the table: ``utils/resources/moved.json``)."""

from motionnet_pl.utils.moved import moved_names

__getattr__ = moved_names(__name__)
