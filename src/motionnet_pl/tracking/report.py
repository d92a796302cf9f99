"""`motionnet-report`: an MLflow sweep -> the paper's table (Markdown, CSV, PNG chart).

One row per child run of a parent run (a Hydra multirun, see ``motionnet_pl.callbacks``), named
by its ``row`` tag (the job's overrides unless the config sets ``row``), with the test metrics
the run logged (``test/<key>``). Where a row matches a row of the paper's Table 1 (by its row
name or its ``method_name`` tag), the paper's numbers are added below ours.
"""

from __future__ import annotations

import csv
import math
import sys
import warnings
from pathlib import Path
from typing import Any

from motionnet_pl.errors import ArgumentParser, friendly_errors
from motionnet_pl.evaluation.metrics import horizon_keys
from motionnet_pl.evaluation.paper import PAPER_SUFFIX, metric_keys, paper_row_for, paper_rows
from motionnet_pl.evaluation.table import format_horizon_table, format_table

NAN = float("nan")

METRIC_KEYS: tuple[str, ...] = metric_keys()
ERROR_KEYS: tuple[str, ...] = tuple(k for k in METRIC_KEYS if k.startswith("err_"))


def __getattr__(name: str) -> Any:
    # The paper's table lived here as a literal before it became a resource (one release).
    if name == "PAPER_TABLE1":
        warnings.warn(
            f"{__name__}.PAPER_TABLE1 moved to motionnet_pl.evaluation.paper.paper_rows(); the "
            "old name will be removed in the next release",
            DeprecationWarning,
            stacklevel=2,
        )
        return paper_rows()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def run_metrics(run: Any) -> dict[str, float]:
    """A run's test metrics as a ``format_table`` row (NaN where the run logged none)."""
    metrics = run.data.metrics
    row = {k: float(metrics.get(f"test/{k}", NAN)) for k in METRIC_KEYS}
    row.update({k: float(metrics[f"test/{k}"]) for k in horizon_keys() if f"test/{k}" in metrics})
    if "test/seconds_per_clip" in metrics:
        row["s_per_clip"] = float(metrics["test/seconds_per_clip"])
    return row


def child_runs(client: Any, parent_id: str) -> list[Any]:
    """The child runs of ``parent_id``, oldest first."""
    parent = client.get_run(parent_id)
    return client.search_runs(
        [parent.info.experiment_id],
        filter_string=f"tags.mlflow.parentRunId = '{parent_id}'",
        order_by=["attributes.start_time ASC"],
        max_results=10_000,
    )


def latest_parent(client: Any, experiment: str) -> str:
    """The newest sweep parent run of an experiment (ValueError naming it when there is none)."""
    exp = client.get_experiment_by_name(experiment)
    if exp is None:
        names = [e.name for e in client.search_experiments()]
        raise ValueError(f"--experiment {experiment!r}: no such MLflow experiment; have {names}")
    runs = client.search_runs(
        [exp.experiment_id],
        filter_string="tags.sweep = 'parent'",
        order_by=["attributes.start_time DESC"],
        max_results=1,
    )
    if not runs:
        raise ValueError(
            f"--experiment {experiment!r} has no sweep parent run: launch a multirun "
            "(motionnet-train -m ...) or pass --parent RUN_ID"
        )
    return runs[0].info.run_id


def sweep_rows(runs: list[Any]) -> tuple[dict[str, dict[str, float]], list[dict[str, Any]]]:
    """Table rows of the runs (ours, then the matching paper rows) and one record per row.

    Records: ``{"method", "source" ("ours" | "paper"), "run_id", "paper_row"}``.
    """
    rows: dict[str, dict[str, float]] = {}
    records: list[dict[str, Any]] = []
    matched: list[str] = []
    for run in runs:
        tags = run.data.tags
        name = tags.get("row") or run.info.run_name or run.info.run_id
        base, k = name, 2
        while name in rows:  # two runs with the same overrides: keep both
            name, k = f"{base} #{k}", k + 1
        paper = paper_row_for(tags.get("row"), tags.get("method_name"))
        rows[name] = run_metrics(run)
        records.append(
            {"method": name, "source": "ours", "run_id": run.info.run_id, "paper_row": paper}
        )
        if paper and paper not in matched:
            matched.append(paper)
    for paper in matched:
        name = paper + PAPER_SUFFIX
        rows[name] = paper_rows()[paper]
        records.append({"method": name, "source": "paper", "run_id": "", "paper_row": paper})
    return rows, records


def run_network(client: Any, run_id: str) -> dict[str, Any]:
    """``{"backbone": class name, "parameters": count}`` of the network run ``run_id`` logged
    (its model or checkpoint, rebuilt by ``checkpoints.load_network``); ``{}`` for a run
    without one."""
    import tempfile

    from motionnet_pl.checkpoints.loader import load_network
    from motionnet_pl.errors import UserError
    from motionnet_pl.tracking.model import run_model_checkpoint

    with tempfile.TemporaryDirectory(prefix="motionnet-report-") as tmp:
        try:
            path, _ = run_model_checkpoint(client.tracking_uri, run_id, tmp)
            net = load_network(path).net
        except UserError:
            return {}
    backbone = getattr(net, "backbone", net)
    return {
        "backbone": type(backbone).__name__,
        "parameters": sum(p.numel() for p in net.parameters()),
    }


def write_csv(rows: dict[str, dict[str, float]], records: list[dict], path: Path) -> Path:
    """CSV: method, source, run id, every metric (metres, fractions, seconds; empty = NaN),
    then the run's backbone and parameter count when the records have them (``run_network``)."""
    keys = [*METRIC_KEYS, "s_per_clip"]
    with path.open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["method", "source", "run_id", *keys, "backbone", "parameters"])
        for rec in records:
            values = rows[rec["method"]]
            cells = [values.get(k, NAN) for k in keys]
            writer.writerow(
                [rec["method"], rec["source"], rec["run_id"]]
                + ["" if math.isnan(v) else f"{v:.6g}" for v in cells]
                + [rec.get("backbone", ""), rec.get("parameters", "")]
            )
    return path


def write_chart(rows: dict[str, dict[str, float]], path: Path) -> Path:
    """Grouped bar chart of the six error columns (metres) per row; paper rows hatched."""
    import numpy as np
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    names = list(rows)
    fig = Figure(figsize=(max(6.0, 1.2 * len(ERROR_KEYS)), 4.0), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    x = np.arange(len(ERROR_KEYS))
    width = 0.8 / max(1, len(names))
    for i, name in enumerate(names):
        values = [rows[name].get(k, NAN) for k in ERROR_KEYS]
        ax.bar(
            x + (i - (len(names) - 1) / 2) * width,
            np.nan_to_num(values, nan=0.0),
            width,
            label=name,
            hatch="//" if name.endswith(PAPER_SUFFIX) else None,
        )
    ax.set_xticks(x, [k.removeprefix("err_").replace("_", " ") for k in ERROR_KEYS])
    ax.set_ylabel("L2 error at 1 s (m)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    return path


def write_report(
    rows: dict[str, dict[str, float]], records: list[dict], out_dir: str | Path
) -> dict[str, Path]:
    """Write ``report.md``, ``report.csv`` and ``report.png`` into ``out_dir``."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    md = out_dir / "report.md"
    horizons = format_horizon_table(rows)
    md.write_text(
        format_table(rows) + (f"\nErrors at every horizon:\n\n{horizons}" if horizons else "")
    )
    return {
        "md": md,
        "csv": write_csv(rows, records, out_dir / "report.csv"),
        "png": write_chart(rows, out_dir / "report.png"),
    }


def report_sweep(
    client: Any, parent_id: str, out_dir: str | Path, log: bool = True, networks: bool = False
) -> dict:
    """The report of the children of ``parent_id``, written to ``out_dir`` and logged to it;
    ``networks``: each run's records also name its backbone and parameter count
    (``run_network``: its logged model, loaded).

    Returns ``{"rows", "records", "paths", "table"}``.
    """
    runs = child_runs(client, parent_id)
    if not runs:
        raise ValueError(f"--parent {parent_id}: that run has no child runs")
    rows, records = sweep_rows(runs)
    if networks:
        for rec in records:
            if rec["source"] == "ours":
                rec.update(run_network(client, rec["run_id"]))
    paths = write_report(rows, records, out_dir)
    if log:
        for path in paths.values():
            client.log_artifact(parent_id, str(path), "report")
    return {"rows": rows, "records": records, "paths": paths, "table": paths["md"].read_text()}


def build_parser() -> ArgumentParser:
    p = ArgumentParser(prog="motionnet-report", description=main.__doc__)
    p.add_argument("--tracking-uri", required=True, help="e.g. sqlite:///runs/mlflow.db")
    p.add_argument("--experiment", help="MLflow experiment; its newest sweep unless --parent")
    p.add_argument("--parent", help="the sweep's parent run id")
    p.add_argument("--out", required=True, help="folder for report.md, report.csv, report.png")
    p.add_argument("--no-log", action="store_true", help="do not upload to the parent run")
    p.add_argument(
        "--networks",
        action="store_true",
        help="load each run's logged model: its backbone and parameter count in report.csv",
    )
    return p


# report_sweep and latest_parent refuse a run or experiment that is not there with ValueError.
@friendly_errors(also=(ValueError,))
def main(argv: list[str] | None = None) -> int:
    """`motionnet-report`: the paper-style table of an MLflow sweep."""
    p = build_parser()
    args = p.parse_args(argv)
    from mlflow.exceptions import MlflowException
    from mlflow.tracking import MlflowClient

    from motionnet_pl.tracking.store import TrackingError, check_tracking_uri

    if not (args.experiment or args.parent):
        p.error("give --experiment NAME or --parent RUN_ID")
    try:
        if (
            args.tracking_uri.startswith("sqlite:///")
            and not Path(args.tracking_uri[len("sqlite:///") :]).is_file()
        ):
            raise ValueError(f"--tracking-uri {args.tracking_uri}: no such SQLite file")
        check_tracking_uri(args.tracking_uri)
        client = MlflowClient(tracking_uri=args.tracking_uri)
        parent = args.parent or latest_parent(client, args.experiment)
        result = report_sweep(client, parent, args.out, log=not args.no_log, networks=args.networks)
    except MlflowException as err:  # the store answered with an error: not a bug of ours
        raise TrackingError(f"--tracking-uri {args.tracking_uri}: {err}") from err
    print(result["table"])
    for path in result["paths"].values():
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
