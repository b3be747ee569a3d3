"""adaptation.config: TrainConfig (the paper's values), train.toml and command-line overrides."""

from __future__ import annotations

import pytest

from adaptforce.adaptation.config import TrainConfig, load_train_config
from adaptforce.errors import InputError


def test_config_defaults_are_the_papers() -> None:
    cfg = TrainConfig()
    assert cfg.layer_sizes == (3, 6, 3, 1)
    assert (cfg.epochs, cfg.learning_rate, cfg.batch_size, cfg.micro_batches) == (200, 1e-4, 64, 4)
    assert cfg.micro_batch_mode == "accumulate"


def test_config_from_toml_and_overrides(tmp_path) -> None:
    p = tmp_path / "train.toml"
    p.write_text('hidden = [32, 16]\nepochs = 7\nmicro_batch_mode = "sequential"\n')
    cfg = load_train_config(p, {"seed": 3})
    assert (cfg.hidden, cfg.epochs, cfg.micro_batch_mode, cfg.seed) == ((32, 16), 7, "sequential", 3)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("epochs = 0\n", "train.toml: epochs = 0 is out of range"),
        ("learning_rate = -1.0\n", "learning_rate"),
        ("hiddn = [6, 3]\n", "unknown key 'hiddn'"),
        ("batch_size = 64\nmicro_batches = 5\n", "multiple of micro_batches"),
        ('micro_batch_mode = "parallel"\n', "micro_batch_mode"),
    ],
)
def test_config_errors_name_the_key(tmp_path, text: str, match: str) -> None:
    p = tmp_path / "train.toml"
    p.write_text(text)
    with pytest.raises(InputError, match=match):
        load_train_config(p)


def test_override_errors_name_the_command_line() -> None:
    with pytest.raises(InputError, match="command line: epochs"):
        load_train_config(None, {"epochs": -5})
