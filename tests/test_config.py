import pytest

from atnet_rl.config import ConfigError, load_config, save_config

YAML = """
seed: 0
env:
  image_size: 64
  cameras: [first_person, third_person]
loss:
  gamma: 0.99
presets:
  paper:
    env:
      image_size: 299
    loss:
      gamma: 0.9
"""


@pytest.fixture
def path(tmp_path):
    p = tmp_path / "job.yaml"
    p.write_text(YAML)
    return p


def test_overrides_are_parsed_as_yaml(path):
    cfg = load_config(path, ["seed=3", "loss.gamma=0.5", "env.cameras=[a]"])
    assert cfg.seed == 3 and cfg.loss.gamma == 0.5 and list(cfg.env.cameras) == ["a"]


def test_preset_applies_before_other_overrides_whatever_the_order(path):
    cfg = load_config(path, ["loss.gamma=0.1", "preset=paper"])
    assert cfg.env.image_size == 299 and cfg.loss.gamma == 0.1


def test_unknown_key_names_it_and_the_nearest(path):
    with pytest.raises(ConfigError, match=r"'env.image_sise'.*'env.image_size'"):
        load_config(path, ["env.image_sise=3"])


def test_unknown_preset_lists_the_available_ones(path):
    with pytest.raises(ConfigError, match=r"unknown preset 'fast'.*paper"):
        load_config(path, ["preset=fast"])


def test_malformed_override(path):
    with pytest.raises(ConfigError, match="key=value"):
        load_config(path, ["seed"])


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        load_config(tmp_path / "nope.yaml")


def test_save_round_trip(path, tmp_path):
    cfg = load_config(path, ["seed=7"])
    save_config(cfg, tmp_path / "out" / "config.yaml")
    again = load_config(tmp_path / "out" / "config.yaml")
    assert again == cfg


def test_extends_layers_and_preset_in_their_order(tmp_path, path):
    (tmp_path / "compare.yaml").write_text(
        "extends: job.yaml\ncompare:\n  runs: 2\nloss:\n  gamma: 0.5\n")
    (tmp_path / "tcn.yaml").write_text("env:\n  image_size: 32\nloss:\n  gamma: 0.7\n")
    cfg = load_config(tmp_path / "compare.yaml", ["seed=4", "preset=paper"], layers=["tcn"])
    # base < job file < preset < layer < override
    assert (cfg.seed, cfg.compare.runs, cfg.env.image_size, cfg.loss.gamma) == (4, 2, 32, 0.7)
    assert "presets" not in cfg and "extends" not in cfg
    assert load_config(tmp_path / "compare.yaml").loss.gamma == 0.5
    assert load_config(tmp_path / "compare.yaml", ["preset=paper"]).loss.gamma == 0.9


def test_a_layer_cannot_add_keys_and_an_unknown_layer_lists_the_files(tmp_path, path):
    (tmp_path / "typo.yaml").write_text("env:\n  image_sise: 32\n")
    with pytest.raises(ConfigError, match=r"'env.image_sise' \(layer file .*typo.yaml\).*"
                                          r"'env.image_size'"):
        load_config(path, layers=["typo"])
    with pytest.raises(ConfigError, match=r"no config 'tcn'.*available: \['typo'\]"):
        load_config(path, layers=["tcn"])


def test_a_file_that_extends_itself_is_refused(tmp_path):
    (tmp_path / "a.yaml").write_text("extends: b.yaml\nx: 1\n")
    (tmp_path / "b.yaml").write_text("extends: a.yaml\ny: 2\n")
    with pytest.raises(ConfigError, match="extends itself"):
        load_config(tmp_path / "a.yaml")
