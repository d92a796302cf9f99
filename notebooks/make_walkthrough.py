"""Write ``notebooks/walkthrough.ipynb`` (run: ``python notebooks/make_walkthrough.py``).

The notebook is generated with nbformat so that its JSON is always valid; edit the cells here.
It reads two environment variables: ``MOTIONNET_HOME`` (where data, caches and runs live,
default ``./walkthrough_home``) and ``MOTIONNET_TRAIN_STEPS`` (training steps, default 20).
"""

from __future__ import annotations

from pathlib import Path

import nbformat
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook

CELLS: list[tuple[str, str]] = [
    (
        "md",
        "# MotionNet walk-through\n\n"
        "A synthetic scene in nuScenes format -> BEV input frames -> a tiny freshly trained "
        "MotionNet -> its predictions beside the ground truth (the paper's Figure 5 colours: "
        "grey background, blue vehicle, red pedestrian, orange bicycle, green others) -> a "
        "sweep in MLflow -> the paper-style report.",
    ),
    (
        "code",
        "import io\n"
        "import os\n"
        "import subprocess\n"
        "import sys\n"
        "from pathlib import Path\n\n"
        "import lightning as L\n"
        "from hydra import compose, initialize_config_dir\n"
        "from hydra.core.global_hydra import GlobalHydra\n"
        "from hydra.core.hydra_config import HydraConfig\n"
        "from hydra.utils import instantiate\n"
        "from IPython.display import Image, Markdown, display\n\n"
        "from motionnet_pl.builders import build_module\n"
        "from motionnet_pl.config.compose import CONF_DIR\n"
        "from motionnet_pl.vis import bev as vis\n\n"
        'HOME = Path(os.environ.setdefault("MOTIONNET_HOME", "walkthrough_home")).resolve()\n'
        'STEPS = int(os.environ.get("MOTIONNET_TRAIN_STEPS", "20"))\n'
        "HOME.mkdir(parents=True, exist_ok=True)\n\n\n"
        "def show(fig):\n"
        '    """Display a matplotlib Figure as PNG (vis draws off-screen, Agg)."""\n'
        "    buf = io.BytesIO()\n"
        "    fig.savefig(buf, format='png')\n"
        "    display(Image(buf.getvalue()))\n\n\n"
        "print(HOME, STEPS)",
    ),
    ("md", "## A synthetic scene\n\nThe `smoke` experiment: three short scenes, a 64 x 64 grid."),
    (
        "code",
        "GlobalHydra.instance().clear()\n"
        "with initialize_config_dir(config_dir=CONF_DIR, version_base='1.3'):\n"
        "    cfg = compose('train', overrides=['experiment=smoke'], return_hydra_config=True)\n"
        "HydraConfig.instance().set_config(cfg)\n"
        "datamodule = instantiate(cfg.data, progress=False)\n"
        "datamodule.prepare_data()\n"
        "datamodule.setup()\n"
        "grid = datamodule.grid\n"
        "batch = next(iter(datamodule.test_dataloader()))\n"
        "print(batch['clip_id'], tuple(batch['bev'].shape), grid)",
    ),
    ("md", "## BEV input frames\n\nOccupied cells of the five input sweeps, oldest first."),
    ("code", "show(vis.input_frames_figure(batch['bev'][0], grid))"),
    ("md", "## Train a tiny MotionNet\n\nA few steps only: the point is the plumbing."),
    (
        "code",
        "L.seed_everything(0)\n"
        "module = build_module(cfg)\n"
        "trainer = L.Trainer(\n"
        "    max_steps=STEPS, accelerator='cpu', logger=False, enable_checkpointing=False,\n"
        "    enable_progress_bar=False, limit_val_batches=0, enable_model_summary=False,\n"
        ")\n"
        "trainer.fit(module, datamodule=datamodule)",
    ),
    ("md", "## Predictions beside the ground truth"),
    (
        "code",
        "import torch\n\n"
        "module.eval()\n"
        "with torch.no_grad():\n"
        "    outputs = module(batch['bev'])\n"
        "gt, pred = vis.batch_panels(batch, 0, outputs.cls, module.predict_abs_disp(outputs))\n"
        "show(vis.bev_pair_figure(gt, pred, grid, title=batch['clip_id'][0]))",
    ),
    (
        "md",
        "## A sweep in MLflow and its report\n\n"
        "`motionnet-train -m experiment=smoke seed=1,2` is one MLflow parent run with a child "
        "run per job. The cell below launches it unless the store already holds a sweep.",
    ),
    (
        "code",
        "from mlflow.tracking import MlflowClient\n\n"
        "from motionnet_pl.tracking.report import latest_parent, report_sweep\n\n"
        "uri = f'sqlite:///{HOME}/runs/mlflow.db'\n"
        "client = MlflowClient(tracking_uri=uri)\n"
        "try:\n"
        "    parent = latest_parent(client, 'motionnet-smoke')\n"
        "except ValueError:\n"
        "    train_app = Path(sys.executable).parent / 'motionnet-train'\n"
        "    subprocess.run([str(train_app), '-m', 'experiment=smoke', 'seed=1,2'], check=True)\n"
        "    parent = latest_parent(client, 'motionnet-smoke')\n"
        "children = client.search_runs(\n"
        "    [client.get_run(parent).info.experiment_id],\n"
        "    filter_string=f\"tags.mlflow.parentRunId = '{parent}'\",\n"
        ")\n"
        "print(parent, [c.data.tags['row'] for c in children])",
    ),
    (
        "md",
        "## A run's model from Python\n\n"
        "`motionnet_pl.deploy.api.load` rebuilds a run's network from its logged model (the "
        "config and weights it carries, the one loader of `checkpoints.load_network`) and "
        "predicts on a cache, a clip (`predict(bev)`) or a stream of sweeps (`predict_stream`).",
    ),
    (
        "code",
        "from motionnet_pl.deploy.api import load\n\n"
        "model = load(run_id=children[0].info.run_id, tracking_uri=uri)\n"
        "pred = next(model.predict_cache(cfg.data.cache_dir, split='test'))\n"
        "print(pred.clip_id, tuple(pred.cls.shape), tuple(pred.disp.shape))\n"
        "print('moving cells:', int(pred.state.sum()), 'of', pred.state.numel())",
    ),
    (
        "code",
        "result = report_sweep(client, parent, HOME / 'walkthrough_report', log=False, networks=True)\n"
        "display(Markdown(result['table']))\n"
        "display(Image(filename=str(result['paths']['png'])))",
    ),
]


def build() -> nbformat.NotebookNode:
    """The notebook object of ``CELLS``."""
    nb = new_notebook()
    nb.metadata["kernelspec"] = {
        "name": "python3",
        "display_name": "Python 3",
        "language": "python",
    }
    nb.cells = [
        new_markdown_cell(src) if kind == "md" else new_code_cell(src) for kind, src in CELLS
    ]
    return nb


def main() -> Path:
    path = Path(__file__).with_name("walkthrough.ipynb")
    nb = build()
    nbformat.validate(nb)
    nbformat.write(nb, path)
    return path


if __name__ == "__main__":
    print(main())
