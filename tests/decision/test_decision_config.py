"""Validation of the ``decision`` and ``safety`` config keys; each error names its key path."""

from __future__ import annotations

from typing import Any

import pytest
from decision_helpers import make_config

from exo_daemon.config import (
    ConfigError,
    DecisionConfig,
    SafetyConfig,
    config_from_dict,
    default_config,
    packaged_config,
)
from exo_daemon.decision import Decider, safe_mode_index


def test_default_yaml_matches_the_dataclass_defaults() -> None:
    config = default_config()
    assert config.decision == DecisionConfig()
    assert config.safety == SafetyConfig()
    assert config.terrains[safe_mode_index(config)] == "even_ground"


@pytest.mark.parametrize("name", ["hugadb_full", "hugadb_acc_emg"])
def test_packaged_configs_with_other_terrains_still_load(name: str) -> None:
    config = packaged_config(name)
    assert Decider(config).safe_mode == safe_mode_index(config)
    assert config.terrains[safe_mode_index(config)] == "standing"  # the HuGaDB configs' safe mode


def test_safe_mode_names_a_terrain() -> None:
    config = make_config(safety={"safe_mode": "stairs_down"})
    assert Decider(config).safe_mode == 2
    with pytest.raises(ConfigError, match="stairs_sideways") as err:
        make_config(safety={"safe_mode": "stairs_sideways"})
    assert err.value.path == "safety.safe_mode"


@pytest.mark.parametrize(
    ("section", "data", "path"),
    [
        ("decision", {"confidence_threshold": 1.5}, "decision.confidence_threshold"),
        ("decision", {"switch_ticks": 0}, "decision.switch_ticks"),
        ("decision", {"switch_ticks": 2.5}, "decision.switch_ticks"),
        ("decision", {"min_dwell_s": -0.1}, "decision.min_dwell_s"),
        ("decision", {"manual_hold_s": "long"}, "decision.manual_hold_s"),
        ("decision", {"dwell": 1.0}, "decision.dwell"),
        ("decision", {"at_contact": "yes"}, "decision.at_contact"),
        ("decision", {"contact_wait_s": -0.5}, "decision.contact_wait_s"),
        ("safety", {"recovery_s": -1.0}, "safety.recovery_s"),
        ("safety", {"max_age_s": 0.0}, "safety.max_age_s"),
        ("safety", {"max_counter_errors": -1}, "safety.max_counter_errors"),
        ("safety", {"max_deadline_misses": 0}, "safety.max_deadline_misses"),
        ("safety", {"bus_passive_is_fault": "yes"}, "safety.bus_passive_is_fault"),
        ("safety", {"disabled": ["NO_SUCH_FAULT"]}, "safety.disabled[0]"),
        ("safety", {"recovery": [{"code": "NO_SUCH_FAULT", "recovery_s": 1.0}]}, "safety.recovery[0].code"),
        (
            "safety",
            {"recovery": [{"code": "CAN_BUS_OFF", "recovery_s": -2.0}]},
            "safety.recovery[0].recovery_s",
        ),
        ("safety", {"recovery": [{"code": "CAN_BUS_OFF"}]}, "safety.recovery[0].recovery_s"),
        (
            "safety",
            {
                "recovery": [
                    {"code": "CAN_BUS_OFF", "recovery_s": 1.0},
                    {"code": "CAN_BUS_OFF", "recovery_s": 2.0},
                ]
            },
            "safety.recovery[1]",
        ),
    ],
)
def test_bad_values_name_their_key(section: str, data: dict[str, Any], path: str) -> None:
    with pytest.raises(ConfigError) as err:
        config_from_dict({section: data})
    assert err.value.path == path


def test_good_values_are_taken() -> None:
    config = config_from_dict(
        {
            "decision": {"switch_ticks": 8, "manual_hold_s": 2.0},
            "safety": {
                "recovery": [{"code": "DEADLINE_MISSES", "recovery_s": 3}],
                "disabled": ["CAN_NODE_RESET"],
            },
        }
    )
    assert config.decision.switch_ticks == 8 and config.decision.manual_hold_s == 2.0
    assert config.safety.recovery[0].recovery_s == 3.0
    monitor = Decider(config).monitor
    assert monitor.recovery_s["DEADLINE_MISSES"] == 3.0 and monitor.recovery_s["CAN_BUS_OFF"] == 1.0
    assert "CAN_NODE_RESET" not in monitor.recovery_s
