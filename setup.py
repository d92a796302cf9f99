"""Packages of the wheel: everything under src/ plus the configs as ``motionnet_pl.conf``
(pyproject.toml maps that package to the top-level ``conf/``)."""

from setuptools import find_packages, setup

setup(packages=[*find_packages("src"), "motionnet_pl.conf"])
