"""plugins/: the SearchPathPlugin and the example external backbone, path-loaded (PYTHONPATH)
in a fresh interpreter started in an empty folder, without any pip install."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

PLUGINS = Path(__file__).resolve().parents[2] / "plugins"

# Composes `train` with no config folder of its own: only the search-path plugins can find it.
# Then one training step of the example backbone with MotionNet's heads and the base losses.
SCRIPT = textwrap.dedent(
    """
    import torch
    from hydra import compose, initialize
    from hydra.core.hydra_config import HydraConfig
    from hydra.core.plugins import Plugins
    from hydra.plugins.search_path_plugin import SearchPathPlugin

    from motionnet_pl.builders import build_module
    from motionnet_pl.config.resolvers import register_resolvers
    from tests.helpers import tiny_batch

    register_resolvers()
    names = sorted(p.__name__ for p in Plugins.instance().discover(SearchPathPlugin))
    print("plugins", names)
    with initialize(version_base="1.3", config_path=None):
        cfg = compose(
            "train",
            overrides=["model/backbone=example_tiny", "data.num_frames=3"],
            return_hydra_config=True,
        )
        HydraConfig.instance().set_config(cfg)
    module = build_module(cfg)
    print("backbone", type(module.net.backbone).__name__)
    opt = torch.optim.Adam(module.parameters(), lr=1e-2)
    batch = tiny_batch(b=2, t=3, h=8, w=8)
    before = [p.detach().clone() for p in module.net.backbone.parameters()]
    module.train()
    total, values = module.compute_losses(module(batch["bev"]), batch)
    opt.zero_grad()
    total.backward()
    opt.step()
    moved = any(not torch.equal(a, p) for a, p in zip(before, module.net.backbone.parameters()))
    print("loss", float(total), "moved", moved, "terms", sorted(values))
    """
)


COMPOSE_ONLY = (
    "from hydra import compose, initialize\n"
    "with initialize(version_base='1.3', config_path=None):\n"
    "    compose('train')\n"
)


def _run(
    tmp_path: Path, pythonpath: list[Path], script: str = SCRIPT, conf_dir: Path | None = None
) -> subprocess.CompletedProcess:
    repo = PLUGINS.parent
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(str(p) for p in [*pythonpath, repo])}
    env.pop("MOTIONNET_CONF_DIR", None)
    if conf_dir is not None:
        env["MOTIONNET_CONF_DIR"] = str(conf_dir)
    return subprocess.run(
        [sys.executable, "-c", script],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )


@pytest.mark.slow  # trains the external backbone end to end
def test_plugins_compose_from_anywhere_and_train_the_external_backbone(tmp_path):
    proc = _run(tmp_path, [PLUGINS, PLUGINS / "example_backbone"])
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = proc.stdout
    assert "plugins ['ExampleBackboneSearchPathPlugin', 'MotionNetSearchPathPlugin']" in out
    assert "backbone TinyBEVNet" in out
    loss_line = next(line for line in out.splitlines() if line.startswith("loss "))
    _, loss, _, moved, *_ = loss_line.split()
    assert float(loss) > 0 and moved == "True"


def test_a_plugin_pointed_at_an_empty_folder_finds_no_configs(tmp_path):
    # `make install` installs the plugin, so "without it" is emulated by pointing it elsewhere.
    empty = tmp_path / "empty"
    empty.mkdir()
    proc = _run(tmp_path, [PLUGINS], COMPOSE_ONLY, conf_dir=empty)
    assert proc.returncode != 0
    assert "Cannot find primary config 'train'" in proc.stderr


def test_conf_path_of_a_source_checkout_and_its_override(monkeypatch, tmp_path):
    monkeypatch.syspath_prepend(str(PLUGINS))
    from hydra_plugins.motionnet_searchpath.motionnet_searchpath import (
        ENV_CONF_DIR,
        motionnet_conf_path,
    )

    monkeypatch.delenv(ENV_CONF_DIR, raising=False)
    assert motionnet_conf_path() == f"file://{PLUGINS.parent / 'conf'}"
    monkeypatch.setenv(ENV_CONF_DIR, str(tmp_path))
    assert motionnet_conf_path() == f"file://{tmp_path}"
