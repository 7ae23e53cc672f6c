"""The wheel as pip builds it: its licence file, its requirements (a torch range, never a pin)
and its extras. Built once from a copy of the sources (the checkout is left as it was)."""

from __future__ import annotations

import email
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> zipfile.ZipFile:
    pytest.importorskip("setuptools", minversion="77")  # PEP 639's license and license-files
    src = tmp_path_factory.mktemp("sdist")
    for name in ("pyproject.toml", "setup.py", "README.md", "LICENSE"):
        shutil.copy(ROOT / name, src / name)
    shutil.copytree(ROOT / "src", src / "src", ignore=shutil.ignore_patterns("__pycache__", "*.so", "*.egg-info"))
    out = tmp_path_factory.mktemp("wheel")
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation", "-w", str(out),
                    str(src)], check=True, capture_output=True, timeout=600)
    (path,) = out.glob("eventpose-*.whl")
    with zipfile.ZipFile(path) as whl:
        yield whl


def dist_info(whl: zipfile.ZipFile, name: str) -> str:
    (member,) = [m for m in whl.namelist() if re.fullmatch(rf"eventpose-[^/]+\.dist-info/{name}", m)]
    return whl.read(member).decode()


@pytest.mark.slow
def test_the_wheel_carries_the_licence(wheel):
    text = dist_info(wheel, "licenses/LICENSE")
    assert text == (ROOT / "LICENSE").read_text()
    assert text.startswith("MIT License") and "Copyright (c) 2026 the eventpose authors" in text
    assert re.search(r"eventpose-[^/]+\.dist-info/licenses/LICENSE,", dist_info(wheel, "RECORD"))
    metadata = email.message_from_string(dist_info(wheel, "METADATA"))
    assert metadata["License-Expression"] == "MIT"
    assert metadata.get_all("License-File") == ["LICENSE"]


@pytest.mark.slow
def test_the_wheel_asks_for_a_torch_range_and_names_its_extras(wheel):
    metadata = email.message_from_string(dist_info(wheel, "METADATA"))
    requires = metadata.get_all("Requires-Dist")
    core = [r for r in requires if "extra ==" not in r]
    (torch,) = [r for r in core if re.match(r"torch\b", r)]
    assert "==" not in torch and ">=" in torch, torch  # pip keeps a CUDA torch that is in the range
    assert not [r for r in requires if re.match(r"torch\b", r) and "==" in r]
    assert sorted(re.match(r"[\w.-]+", r).group(0) for r in core) == ["numpy", "pyarrow", "torch", "tqdm"]
    assert set(metadata.get_all("Provides-Extra")) == {"formats", "simulate", "plots", "onnx", "tensorboard",
                                                        "all", "test", "bench"}
    assert any(r.startswith("opencv-python-headless") and 'extra == "simulate"' in r for r in requires)
    assert any(r.startswith("matplotlib") and 'extra == "plots"' in r for r in requires)


@pytest.mark.slow
def test_the_wheel_carries_the_recipes(wheel):
    assert "eventpose/configs/paper.toml" in wheel.namelist()
