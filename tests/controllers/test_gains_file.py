"""A user's gains file (``[controller] gains_file``): what it leaves out takes the shipped
value, and a gain an older version read is named in a warning and ignored."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from protocols.errors import ConfigError
from service.core.controllers import RETIRED_GAINS, load_gains


def test_a_file_with_one_gain_takes_the_rest_from_the_shipped_file(tmp_path: Path) -> None:
    path = tmp_path / "gains.toml"
    path.write_text("[adaptive-optimal]\nk1_per_s = 4.5\n")
    mine, shipped = load_gains("adaptive-optimal", gains_file=path), load_gains("adaptive-optimal")
    assert mine.k1_per_s == 4.5
    assert dataclasses.replace(mine, k1_per_s=shipped.k1_per_s) == shipped


def test_an_older_file_s_bank_keys_load_with_a_warning(tmp_path: Path) -> None:
    path = tmp_path / "gains.toml"
    path.write_text('[adaptive-optimal]\nbank_c1 = "1.28 0.857"\nbank_c2 = "23.99 33.8"\n'
                    "falloff_ratio_min = 0.3\nfalloff_ratio_max = 1.0\nk1_per_s = 3.0\n")
    with pytest.warns(UserWarning) as seen:
        gains = load_gains("adaptive-optimal", gains_file=path)
    assert sorted(str(w.message).split("] ")[1].split(":")[0] for w in seen) == \
        sorted(RETIRED_GAINS)
    assert gains.bank_size == load_gains("adaptive-optimal").bank_size


def test_a_gain_no_version_knows_is_still_an_error(tmp_path: Path) -> None:
    path = tmp_path / "gains.toml"
    path.write_text("[adaptive-optimal]\nk1_per_sec = 3.0\n")
    with pytest.raises(ConfigError, match=r"unknown key.*k1_per_sec"):
        load_gains("adaptive-optimal", gains_file=path)
