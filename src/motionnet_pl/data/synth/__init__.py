"""The synthetic world: simulated city scenes written as a nuScenes-format dataset.

``generate_dataset(root, num_scenes, ...)`` (see ``writer``) is the entry point; ``world``
simulates a scene, ``lidar`` casts its sweeps.
"""

from motionnet_pl.data.synth.writer import generate_dataset

__all__ = ["generate_dataset"]
