"""Moved: this path works for one release with a DeprecationWarning; the code lives in
``motionnet_pl.models.backbones.lstm``."""

from motionnet_pl.utils.moved import moved_names

__getattr__ = moved_names(
    __name__,
    {
        "ConvLSTM": "motionnet_pl.models.backbones.lstm",
        "ConvLSTMEncoderDecoder": "motionnet_pl.models.backbones.lstm",
    },
)
