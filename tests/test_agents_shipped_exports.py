"""Exporting a shipped checkpoint (``models/<name>/agent.pt``) again writes the shipped ``policy.npz``.

Every array (weights, biases, action scale and bias, action set) is compared bit for bit, dtype
included, and the header key by key. Two header entries are left out: ``created_utc`` (the time of
the export) and ``env_config_resolved`` (every env default filled in, so it grows when an env gains
a field; the shipped file records the defaults of its day).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from rl_hil.training.deploy import export_checkpoint

MODELS = Path(__file__).resolve().parents[1] / "models"
NAMES = sorted(p.name for p in MODELS.iterdir() if (p / "agent.pt").is_file())
VARYING_HEADER_KEYS = ("created_utc", "env_config_resolved")


def _read(path: Path) -> tuple[dict, dict[str, np.ndarray]]:
    with np.load(path, allow_pickle=False) as npz:
        arrays = {name: npz[name] for name in npz.files}
    header = json.loads(str(arrays.pop("header")[()]))
    return header, arrays


def test_every_model_ships_an_agent_and_its_export():
    assert NAMES and all((MODELS / name / "policy.npz").is_file() for name in NAMES)


@pytest.mark.parametrize("name", NAMES)
def test_exporting_a_shipped_agent_again_gives_its_shipped_policy(tmp_path, name):
    checkpoint = MODELS / name / "agent.pt"
    fresh = export_checkpoint(checkpoint, tmp_path / "policy.npz", checkpoint_name=Path("models") / name / "agent.pt")
    fresh_header, fresh_arrays = _read(fresh)
    shipped_header, shipped_arrays = _read(MODELS / name / "policy.npz")
    assert sorted(fresh_arrays) == sorted(shipped_arrays)
    for key, array in shipped_arrays.items():
        assert fresh_arrays[key].dtype == array.dtype, key
        assert np.array_equal(fresh_arrays[key], array), key
    for key in VARYING_HEADER_KEYS:
        fresh_header.pop(key, None)
        shipped_header.pop(key, None)
    assert fresh_header == shipped_header
