"""Moved: this path works for one release with a DeprecationWarning; the code lives in
``motionnet_pl.deploy.fast``, ``motionnet_pl.deploy.streaming``."""

from motionnet_pl.utils.moved import moved_names

__getattr__ = moved_names(
    __name__,
    {
        "FastPredictor": "motionnet_pl.deploy.fast",
        "InferenceSettings": "motionnet_pl.deploy.fast",
        "PRECISIONS": "motionnet_pl.deploy.fast",
        "STAGES": "motionnet_pl.deploy.streaming",
        "StreamingPrediction": "motionnet_pl.deploy.streaming",
        "StreamingPredictor": "motionnet_pl.deploy.streaming",
        "bf16_supported": "motionnet_pl.deploy.fast",
        "compile_for_inference": "motionnet_pl.deploy.fast",
        "count_batchnorm": "motionnet_pl.deploy.fast",
        "cumulative_steps": "motionnet_pl.deploy.fast",
        "fill_voxels": "motionnet_pl.deploy.streaming",
        "fold_batchnorm": "motionnet_pl.deploy.fast",
        "fold_conv_bn": "motionnet_pl.deploy.fast",
        "voxel_cells": "motionnet_pl.deploy.streaming",
        "voxelise_frames": "motionnet_pl.deploy.streaming",
    },
)
