"""Moved: this path works for one release with a DeprecationWarning; the code lives in
``motionnet_pl.vis.bev``, ``motionnet_pl.vis.cli``."""

from motionnet_pl.utils.moved import moved_names

__getattr__ = moved_names(
    __name__,
    {
        "CLASS_COLOURS": "motionnet_pl.vis.bev",
        "EMPTY": "motionnet_pl.vis.bev",
        "EMPTY_COLOUR": "motionnet_pl.vis.bev",
        "animate_scene": "motionnet_pl.vis.cli",
        "batch_panels": "motionnet_pl.vis.bev",
        "bev_pair_figure": "motionnet_pl.vis.bev",
        "build_parser": "motionnet_pl.vis.cli",
        "cell_to_plot": "motionnet_pl.vis.bev",
        "class_map": "motionnet_pl.vis.bev",
        "colour_image": "motionnet_pl.vis.bev",
        "draw_bev": "motionnet_pl.vis.bev",
        "figure_to_array": "motionnet_pl.vis.bev",
        "input_frames_figure": "motionnet_pl.vis.bev",
        "main": "motionnet_pl.vis.cli",
        "save_figure": "motionnet_pl.vis.bev",
    },
)
