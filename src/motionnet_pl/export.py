"""Moved: this path works for one release with a DeprecationWarning; the code lives in
``motionnet_pl.deploy.export``."""

from motionnet_pl.utils.moved import moved_names

__getattr__ = moved_names(
    __name__,
    {
        "DEFAULT_ATOL": "motionnet_pl.deploy.export",
        "FORMATS": "motionnet_pl.deploy.export",
        "OUTPUT_NAMES": "motionnet_pl.deploy.export",
        "TupleOutput": "motionnet_pl.deploy.export",
        "build_parser": "motionnet_pl.deploy.export",
        "check_export": "motionnet_pl.deploy.export",
        "example_input": "motionnet_pl.deploy.export",
        "export": "motionnet_pl.deploy.export",
        "export_onnx": "motionnet_pl.deploy.export",
        "export_torchscript": "motionnet_pl.deploy.export",
        "load_network": "motionnet_pl.deploy.export",
        "main": "motionnet_pl.deploy.export",
        "run_exported": "motionnet_pl.deploy.export",
    },
)
