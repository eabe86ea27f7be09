"""sb3_dsr.zoo.cores: idle cores from two samples of /proc/stat (what ``make train`` gives torch)."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from sb3_dsr.zoo.cores import busy_cores, idle_cores, read_cpu_times

STAT = "cpu  {user} 0 {system} {idle} {iowait} 0 0 0 0 0\ncpu0 1 2 3 4 5 6 7 8 0 0\n"


def _stat(tmp_path, name: str, **fields: int) -> str:
    path = tmp_path / name
    path.write_text(STAT.format(**fields))
    return str(path)


def test_cpu_times_count_idle_and_iowait_as_not_busy(tmp_path):
    path = _stat(tmp_path, "stat", user=100, system=50, idle=800, iowait=50)
    assert read_cpu_times(path) == (150, 1000)
    assert read_cpu_times(str(tmp_path / "missing")) is None
    (tmp_path / "other").write_text("intr 1 2 3\n")
    assert read_cpu_times(str(tmp_path / "other")) is None


def test_busy_cores_is_the_busy_share_of_the_interval_times_the_cores():
    # 300 of 400 jiffies busy on 4 cores: three cores' worth of work.
    assert busy_cores((1000, 5000), (1300, 5400), 4) == pytest.approx(3.0)
    assert busy_cores((1000, 5000), (1000, 5400), 4) == 0.0
    assert busy_cores((1000, 5000), (1000, 5000), 4) == 0.0  # no time passed


def test_idle_cores_is_all_cores_on_an_idle_machine_and_at_least_one(tmp_path):
    n = os.cpu_count() or 1
    assert idle_cores(0.0, _stat(tmp_path, "still", user=1, system=1, idle=1, iowait=1)) == n  # no work in between
    assert idle_cores(0.0, str(tmp_path / "missing")) == n  # cannot measure: all cores
    assert 1 <= idle_cores(0.2) <= n  # the real /proc/stat


def test_the_module_prints_a_count():
    out = subprocess.run([sys.executable, "-m", "sb3_dsr.zoo.cores", "--interval", "0.1"], capture_output=True,
                         text=True, check=True).stdout  # fmt: skip
    assert 1 <= int(out) <= (os.cpu_count() or 1)
