"""The GPU readiness script's CPU path: the same timing and smoke-run code, at tiny sizes, writes its figures; and
the wheel set (make gpu-wheels) that it installs on a GPU machine without a registry."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from importlib import metadata
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

ROOT = Path(__file__).resolve().parents[2]
GPU_WHEELS = ROOT / ".cache" / "gpu-wheels"
#: What the borrowed GPU machines have (Python 3.12): the wheel set may lean on these and nothing else.
GPU_MACHINE_HAS = {"torch", "numpy", "scipy", "matplotlib", "opencv-python", "opencv-python-headless"}
GPU_PYTHON = ["--python-version", "3.12", "--implementation", "cp", "--only-binary=:all:"]
GPU_PLATFORMS = ["--platform", "manylinux2014_x86_64", "--platform", "manylinux_2_17_x86_64"]
GPU_PLATFORMS += ["--platform", "manylinux_2_28_x86_64"]
MARKERS = {"python_version": "3.12", "python_full_version": "3.12.0", "sys_platform": "linux", "os_name": "posix"}
MARKERS |= {"platform_system": "Linux", "platform_machine": "x86_64", "implementation_name": "cpython", "extra": ""}


def pins() -> dict[str, str]:
    lines = (line.split("#")[0].strip() for line in (ROOT / "constraints.txt").read_text().splitlines())
    return {canonicalize_name(name): version for name, _, version in (line.partition("==") for line in lines if line)}


def run_check(out: Path, *args: str, **env: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        ["bash", str(ROOT / "benchmarks" / "gpu_check.sh"), str(out), "--device", "cpu", "--quick", *args],
        cwd=ROOT, capture_output=True, text=True, timeout=400, env={**os.environ, "PYTHON": sys.executable, **env},
    )  # fmt: skip


@pytest.mark.skipif(not GPU_WHEELS.is_dir(), reason="no wheel folder: run make gpu-wheels first")
def test_gpu_wheels_install_into_a_clean_target_and_need_only_what_the_gpu_machine_has(tmp_path):
    target = tmp_path / "site"
    wheels = sorted(map(str, GPU_WHEELS.glob("*.whl")))
    result = subprocess.run(
        [sys.executable, "-m", "pip", "install", "-q", "--no-index", "--no-deps", "--target", str(target),
         *GPU_PYTHON, *GPU_PLATFORMS, *wheels],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr[-2000:]
    installed = {canonicalize_name(d.metadata["Name"]): d for d in metadata.distributions(path=[str(target)])}
    assert len(installed) == len(wheels) and {"stable-baselines3", "gymnasium", "pytest"} <= set(installed)
    assert not installed.keys() & {"torch", "numpy"}
    pinned = pins()
    for name, dist in installed.items():
        assert pinned.get(name, dist.version) == dist.version, f"{name} {dist.version}: constraints.txt pins it"
        for text in dist.requires or []:
            req = Requirement(text)
            if req.marker is not None and not req.marker.evaluate(MARKERS):
                continue
            dep = canonicalize_name(req.name)
            assert dep in installed or dep in GPU_MACHINE_HAS, (
                f"{name} needs {req}: add it to benchmarks/gpu_wheels.txt"
            )
            if dep in installed:
                assert req.specifier.contains(installed[dep].version, prereleases=True), (name, req)


@pytest.mark.slow
def test_gpu_check_installs_a_wheel_folder_and_runs_without_a_registry(tmp_path):
    """The wheel path of gpu_check.sh, with the wheel list downloaded for this interpreter (network)."""
    wheels = tmp_path / "wheels"
    result = subprocess.run(
        [sys.executable, "-m", "pip", "download", "-q", "--no-deps", "--only-binary=:all:", "-c",
         str(ROOT / "constraints.txt"), "-r", str(ROOT / "benchmarks" / "gpu_wheels.txt"), "-d", str(wheels)],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    if result.returncode != 0:
        pytest.skip(f"pip download failed (no network?): {result.stderr[-500:]}")
    out = tmp_path / "check.json"
    result = run_check(out, "--smoke-seconds", "0", GPU_WHEELS=str(wheels), GPU_SCRATCH=str(tmp_path / "site"))
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    assert f"installed {len(list(wheels.glob('*.whl')))} wheels" in result.stdout
    assert "smoke run: left out" in result.stdout
    report = json.loads(out.read_text())
    assert set(report["step_timings"]) == {"drq", "drq_dsr_paper", "drq_dsr_reference"}
    assert "smoke_run" not in report


@pytest.mark.slow
def test_gpu_check_runs_its_cpu_path_and_writes_every_figure(tmp_path):
    out = tmp_path / "check.json"
    result = run_check(out, "--smoke-seconds", "8", GPU_WHEELS=str(tmp_path / "none"))  # no wheel folder: as installed
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    report = json.loads(out.read_text())
    assert report["info"]["device"] == "cpu"
    assert set(report["step_timings"]) == {"drq", "drq_dsr_paper", "drq_dsr_reference"}
    for row in report["step_timings"].values():
        assert 0 < row["min_s"] <= row["median_s"] <= row["max_s"]
    smoke = report["smoke_run"]
    assert smoke["gradient_steps"] > 0 and smoke["agent_steps"] > smoke["gradient_steps"]
    assert "smoke run:" in result.stdout
