"""SearchPathPlugin of the example backbone (``hydra_plugins`` is a namespace package)."""

from hydra.core.config_search_path import ConfigSearchPath
from hydra.plugins.search_path_plugin import SearchPathPlugin


class ExampleBackboneSearchPathPlugin(SearchPathPlugin):
    """Appends ``pkg://motionnet_example_backbone.conf``: its ``model/backbone/example_tiny``
    joins the ``model/backbone`` group of motionnet-train."""

    def manipulate_search_path(self, search_path: ConfigSearchPath) -> None:
        search_path.append(
            provider="motionnet-example-backbone", path="pkg://motionnet_example_backbone.conf"
        )
