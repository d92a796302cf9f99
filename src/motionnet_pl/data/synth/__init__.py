"""The synthetic world: simulated city scenes written as a nuScenes-format dataset.

``generate_dataset(root, num_scenes, ..., world=...)`` (see ``writer``) is the entry point;
``config`` holds the world settings (labelling jitter, class mix), ``world`` simulates a scene
on the ground of ``terrain`` with the signals and car following of ``traffic``, ``lidar`` casts
its sweeps.
"""

from motionnet_pl.data.synth.writer import generate_dataset

__all__ = ["generate_dataset"]
