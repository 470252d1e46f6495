from pathlib import Path

import pytest
from omegaconf import OmegaConf

from atnet_rl.config import (
    ConfigError,
    leaf_keys,
    load_config,
    run_cli,
    save_config,
    schema_keys,
)
from atnet_rl.ddpg_recipe.config import DDPGConfig
from atnet_rl.embedding_trainer import load_embedding_config
from atnet_rl.embedding_trainer_config import JOB_SCHEMAS, CompareJobConfig, EmbeddingTrainConfig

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


# -- typed configs: the recipes' real YAML files with their schemas -----------------------------

ROOT = Path(__file__).resolve().parents[1]
DDPG_YAML = ROOT / "recipes" / "configs" / "ddpg_pour.yaml"
EMBEDDING_DIR = ROOT / "recipes" / "configs" / "embedding"


def _file_keys(path: Path) -> set[str]:
    """The leaf keys of a job file and the files it extends, without ``presets``."""
    node = OmegaConf.load(path)
    parent = node.pop("extends", None)
    node.pop("presets", None)
    keys = set(leaf_keys(node))
    return keys | (_file_keys(path.parent / parent) if parent else set())


def test_ddpg_yaml_and_schema_have_the_same_keys():
    assert _file_keys(DDPG_YAML) == set(schema_keys(DDPGConfig))


@pytest.mark.parametrize("job", sorted(JOB_SCHEMAS))
def test_embedding_job_files_and_schemas_have_the_same_keys(job):
    assert _file_keys(EMBEDDING_DIR / f"{job}.yaml") == set(schema_keys(JOB_SCHEMAS[job]))


def test_variant_files_and_presets_only_hold_schema_keys():
    base = set(schema_keys(EmbeddingTrainConfig))
    variants = [p for p in EMBEDDING_DIR.glob("*.yaml") if p.stem not in JOB_SCHEMAS]
    assert len(variants) >= 8
    for path in variants:
        assert set(leaf_keys(OmegaConf.load(path))) <= base, path
    for path, keys in [(EMBEDDING_DIR / "base.yaml", base),
                       (DDPG_YAML, set(schema_keys(DDPGConfig)))]:
        for name, preset in OmegaConf.load(path).presets.items():
            assert set(leaf_keys(preset)) <= keys, (path, name)


def test_schema_types_the_values_on_load():
    cfg = load_config(DDPG_YAML, ["seed=7", "env.image_size='96'", "optim.lr_actor=1e-3",
                                  "expert.fps=30", "demos.counts.train_play=2"], schema=DDPGConfig)
    assert type(cfg.seed) is int and cfg.seed == 7
    assert type(cfg.env.image_size) is int and cfg.env.image_size == 96
    assert type(cfg.optim.lr_actor) is float and cfg.optim.lr_actor == 0.001
    assert type(cfg.expert.fps) is float and cfg.expert.fps == 30.0
    assert type(cfg.demos.counts.train_play) is int and cfg.demos.counts.train_play == 2
    assert type(cfg.eval.video_fps) is float  # 20 in the YAML
    assert cfg.expert.video is None and cfg.embedding.checkpoints.atnet is None
    assert all(type(n) is int for n in cfg.network.hidden_sizes)
    assert list(cfg.embedding.overrides) == []


def test_embedding_schema_types_the_values_on_load():
    cfg = load_embedding_config(EMBEDDING_DIR, "att13", ["train.max_iterations=7", "optim.lr=1e-3",
                                                         "eval.attributes=null"])
    assert type(cfg.train.max_iterations) is int and cfg.train.max_iterations == 7
    assert type(cfg.optim.lr) is float and cfg.optim.lr == 0.001
    assert list(cfg.embedding.levels) == [1, 3] and cfg.eval.attributes is None
    assert OmegaConf.get_type(cfg) is EmbeddingTrainConfig
    assert OmegaConf.get_type(load_embedding_config(EMBEDDING_DIR, job="compare")) \
        is CompareJobConfig


@pytest.mark.parametrize(("override", "message"), [
    ("env.image_size=abc", r"env.image_size must be an int, got 'abc' \(command line\)"),
    ("env.image_size=1.5", r"env.image_size must be an int, got 1.5"),
    ("optim.lr_actor=fast", r"optim.lr_actor must be a number, got 'fast'"),
    ("optim.lr_actor=true", r"optim.lr_actor must be a number, got True"),
    ("state.time_feature=1", r"state.time_feature must be true or false, got 1"),
    ("state.time_feature=null", r"state.time_feature must be true or false, got null"),
    ("run.name=null", r"run.name must be a string, got null"),
    ("env.layout=true", r"env.layout must be one of \[.expert., .random.\], got True"),
    ("expert.fps=fast", r"expert.fps must be a number or null, got 'fast'"),
    ("network.hidden_sizes=[16,x]", r"hidden_sizes must be a list of ints, got \[16, 'x'\]"),
    ("network.hidden_sizes=16", r"network.hidden_sizes must be a list of ints, got 16"),
    ("demos.counts.train_play=many", r"demos.counts.train_play must be an int, got 'many'"),
])  # fmt: skip
def test_a_wrong_type_names_the_key_the_value_and_the_type(override, message):
    with pytest.raises(ConfigError, match=message):
        load_config(DDPG_YAML, [override], schema=DDPGConfig)


def test_unknown_key_names_the_nearest_with_a_schema():
    with pytest.raises(ConfigError, match=r"'env.image_sise' \(command line\).*'env.image_size'"):
        load_config(DDPG_YAML, ["env.image_sise=3"], schema=DDPGConfig)
    with pytest.raises(ConfigError, match=r"'optim.lr_actr'.*'optim.lr_actor'"):
        load_config(DDPG_YAML, ["optim.lr_actr=1"], schema=DDPGConfig)
    with pytest.raises(ConfigError, match=r"'train.max_iteration'.*'train.max_iterations'"):
        load_embedding_config(EMBEDDING_DIR, "tcn", ["train.max_iteration=1"])


def test_preset_applies_with_a_schema():
    cfg = load_config(DDPG_YAML, ["optim.utd_ratio=2", "preset=paper"], schema=DDPGConfig)
    assert cfg.env.image_size == 299 and cfg.demos.preset == "paper"
    assert cfg.embedding.paper_preset is True and cfg.run.name == "paper"
    assert type(cfg.optim.utd_ratio) is float and cfg.optim.utd_ratio == 2.0  # override after
    tcn = load_embedding_config(EMBEDDING_DIR, "tcn", ["preset=paper"])
    assert (tcn.embedding.architecture, tcn.embedding.image_size) == ("TCN", 299)
    assert tcn.embedding.bn_momentum is None and tcn.optim.lr == 1e-4


def test_yaml_without_a_schema_key_or_with_an_extra_one_is_refused(tmp_path):
    text = DDPG_YAML.read_text()
    lacking = tmp_path / "lacking.yaml"
    lacking.write_text(text.replace("  num_beads: 30", "  # num_beads: 30", 1))
    with pytest.raises(ConfigError, match=r"no value for \['env.num_beads'\].*DDPGConfig"):
        load_config(lacking, schema=DDPGConfig)
    extra = tmp_path / "extra.yaml"
    extra.write_text(text.replace("  num_beads: 30", "  num_beads: 30\n  num_cups: 2", 1))
    with pytest.raises(ConfigError, match=r"'env.num_cups' \(config file .*extra.yaml\)"):
        load_config(extra, schema=DDPGConfig)


def test_a_layer_of_the_wrong_type_names_its_file(tmp_path):
    (tmp_path / "base.yaml").write_text((EMBEDDING_DIR / "base.yaml").read_text())
    (tmp_path / "bad.yaml").write_text("embedding:\n  levels: [1, two]\n")
    with pytest.raises(ConfigError, match=r"embedding.levels must be a list of ints, got "
                                          r"\[1, 'two'\] \(layer file .*bad.yaml\)"):
        load_embedding_config(tmp_path, "bad")


def test_typed_save_round_trip(tmp_path):
    cfg = load_config(DDPG_YAML, ["seed=7"], schema=DDPGConfig)
    save_config(cfg, tmp_path / "config.yaml")
    assert load_config(tmp_path / "config.yaml", schema=DDPGConfig) == cfg


def test_run_cli_runs_main_on_the_arguments():
    calls = []
    run_cli(calls.append, ["seed=3", "x=1"], "doc", "c.yaml")
    assert calls == [["seed=3", "x=1"]]


@pytest.mark.parametrize("flag", ["-h", "--help"])
def test_run_cli_prints_the_docstring_and_the_config_for_help(capsys, flag):
    calls = []
    run_cli(calls.append, ["seed=3", flag], """Trains a thing.

        python recipes/thing.py seed=1
    """, "recipes/configs/thing.yaml")
    out = capsys.readouterr().out
    assert calls == []
    assert out == ("Trains a thing.\n\npython recipes/thing.py seed=1\n\nEvery key of "
                   "recipes/configs/thing.yaml (each one commented there) is overridable as "
                   "key=value.\n")


def test_run_cli_ends_a_config_error_with_its_message_and_status_2(capsys):
    def main(argv):
        load_config(DDPG_YAML, argv)

    with pytest.raises(SystemExit) as ended:
        run_cli(main, ["collector.total_framez=3"], "doc", "c.yaml")
    assert ended.value.code == 2
    err = capsys.readouterr().err
    assert err.endswith(": error: unknown config key 'collector.total_framez' (command line); "
                        "did you mean 'collector.total_frames'?\n")


def test_run_cli_lets_other_errors_through():
    def main(argv):
        raise KeyError("a bug, not an input")

    with pytest.raises(KeyError, match="a bug"):
        run_cli(main, [], "doc", "c.yaml")
