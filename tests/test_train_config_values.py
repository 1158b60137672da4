"""Every training config in ``config/train/`` loads to the values it loaded to when they were recorded.

``tests/data/train_config_values.json`` holds, per file, the options class of its agent and
``to_mapping`` of the loaded :class:`~rl_hil.training.config.TrainConfig` (every field, defaults
filled in; JSON keeps ints and floats apart). It was written with the code before the options were
split by what they configure, so this test shows that field names, defaults, toolbox names and YAML
keys survived the move. A deliberate change of a config or of a default updates the record.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from rl_hil.agents.option_fields import to_mapping
from rl_hil.training.config import load_train_config

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = sorted((ROOT / "config" / "train").glob("*.yaml"))
RECORDED = json.loads((ROOT / "tests" / "data" / "train_config_values.json").read_text(encoding="utf-8"))


def test_every_config_has_a_record():
    assert CONFIGS and sorted(RECORDED) == [p.name for p in CONFIGS]


@pytest.mark.parametrize("path", CONFIGS, ids=lambda p: p.name)
def test_config_loads_to_the_recorded_values(path):
    config = load_train_config(path)
    recorded = RECORDED[path.name]
    assert type(config.agent_options).__name__ == recorded["agent_options_class"]
    # Compared as JSON text: 1 and 1.0 differ there (not under ==), and keys are sorted because the
    # fields of an options class may come in another order once they are shared through a base class.
    assert json.dumps(to_mapping(config), sort_keys=True) == json.dumps(recorded["values"], sort_keys=True)
