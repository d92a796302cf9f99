"""The wheel carries the configs: build it from a copy of the checkout, install it into a fresh
virtual environment outside the checkout and train there (``debug=fdr``).

The fresh venv reuses the shared venv's installed dependencies through a ``.pth`` line (no
downloads); that line adds the folder only, so the shared venv's editable install of this
checkout (its own ``.pth``) is not seen: the package and its configs come from the wheel.
"""

from __future__ import annotations

import os
import shutil
import site
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def build_wheel(out: Path) -> Path:
    src = out / "checkout"
    src.mkdir(parents=True)
    for name in ("pyproject.toml", "setup.py", "README.md"):
        shutil.copy2(ROOT / name, src / name)
    ignore = shutil.ignore_patterns("__pycache__", "*.egg-info")
    shutil.copytree(ROOT / "src", src / "src", ignore=ignore)
    shutil.copytree(ROOT / "conf", src / "conf", ignore=ignore)
    dist = out / "dist"
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q"]
        + ["-w", str(dist), str(src)],
        check=True,
        capture_output=True,
        timeout=300,
    )
    (wheel,) = dist.glob("motionnet_pl-*.whl")
    return wheel


@pytest.mark.slow  # builds a wheel and a venv, then one fast_dev_run
def test_the_wheel_carries_the_configs_and_trains_outside_the_checkout(tmp_path):
    wheel = build_wheel(tmp_path)
    names = zipfile.ZipFile(wheel).namelist()
    conf = sorted(ROOT.joinpath("conf").rglob("*.yaml"))
    assert {f"motionnet_pl/conf/{p.relative_to(ROOT / 'conf')}" for p in conf} <= set(names)

    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=120)
    (py_site,) = (venv / "lib").glob("python3*/site-packages")
    (py_site / "shared_deps.pth").write_text("\n".join(site.getsitepackages()) + "\n")
    pip = [str(venv / "bin" / "python"), "-m", "pip", "install", "--no-deps", "-q", str(wheel)]
    subprocess.run(pip, check=True, capture_output=True, timeout=300)

    work = tmp_path / "elsewhere"
    work.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "MOTIONNET_CONF_DIR")}
    env.update(MOTIONNET_HOME=str(work / "home"), PYTHONUNBUFFERED="1")
    where = subprocess.run(
        [str(venv / "bin" / "python"), "-c", "import motionnet_pl.train as t; print(t.CONF_DIR)"],
        cwd=work,
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    assert where.stdout.strip() == str(py_site / "motionnet_pl" / "conf")
    # debug=fdr on a small synthetic world (the default one takes minutes to write).
    small = ["data.synthetic.num_scenes=3", "data.synthetic.duration_s=3.5", "data.batch_size=1"]
    proc = subprocess.run(
        [str(venv / "bin" / "motionnet-train"), "debug=fdr", *small],
        cwd=work,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "| MotionNet |" in proc.stdout
    assert list((work / "home" / "runs" / "debug").glob("*/eval_table.md"))
