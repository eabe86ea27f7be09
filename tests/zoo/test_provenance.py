"""The machine record of a run: this process's CPU, versions and code revision, and the precision the model's
encoder actually computes in (bf16 only where "auto" found native bf16, or where it was asked for)."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest
import torch as th
from stable_baselines3 import SAC

from sb3_dsr import DrQ
from sb3_dsr.drq.policies import cpu_has_native_bf16
from sb3_dsr.zoo import provenance
from tests.toy_env import PixelPointMassEnv

SMALL = {"buffer_size": 100, "learning_starts": 10, "batch_size": 8, "device": "cpu"}


@pytest.mark.parametrize("precision", ["auto", "fp32", "bf16"])
def test_record_names_the_encoder_dtype_the_model_computes_in(precision):
    model = DrQ(
        "CnnPolicy", PixelPointMassEnv(size=24), policy_kwargs={"encoder_kwargs": {"precision": precision}}, **SMALL
    )
    record = provenance.machine_record(model)
    native = cpu_has_native_bf16()
    expected = {"auto": "bfloat16" if native else "float32", "fp32": "float32", "bf16": "bfloat16"}[precision]
    assert record["encoder_dtype"] == expected
    assert record["device"] == "cpu" and record["cpu_native_bf16"] is native
    assert record["torch"] == th.__version__ and record["torch_threads"] == th.get_num_threads()
    json.dumps(record)  # it goes into the run file


def test_stock_policy_has_no_encoder_dtype_and_no_model_no_device():
    model = SAC("CnnPolicy", PixelPointMassEnv(size=36), **SMALL)
    assert provenance.encoder_dtype(model) is None
    record = provenance.machine_record()
    assert "device" not in record and record["cpu"] == provenance.cpu_model() != ""


@pytest.mark.skipif(shutil.which("git") is None, reason="needs git")
def test_code_revision_is_this_checkouts_commit_or_none_outside_one():
    package = Path(provenance.__file__).resolve().parents[1]
    head = subprocess.run(["git", "-C", str(package), "rev-parse", "HEAD"], capture_output=True, text=True)
    revision = provenance.code_revision()
    if head.returncode != 0:
        assert revision is None  # an installed copy
    else:
        assert revision is not None and revision.removesuffix("+dirty") == head.stdout.strip()
