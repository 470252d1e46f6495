"""The library's docstring examples run: a module whose example goes stale fails here."""

import doctest
import importlib
import pkgutil

import pytest

import atnet_rl

# Every module of the library.
MODULES = sorted(info.name for info in pkgutil.walk_packages(atnet_rl.__path__, "atnet_rl."))


# Modules whose examples are their main documentation: an example lost in an edit fails here.
WITH_EXAMPLES = {
    "atnet_rl.losses", "atnet_rl.metrics", "atnet_rl.metrics.alignment",
    "atnet_rl.metrics.classification", "atnet_rl.metrics.kendall", "atnet_rl.metrics.neighbours",
    "atnet_rl.replay", "atnet_rl.nets",
    "atnet_rl.nets.atnet", "atnet_rl.nets.tcn", "atnet_rl.nets.factory",
    "atnet_rl.transforms.embedding", "atnet_rl.transforms.expert_reward", "atnet_rl.files",
    "atnet_rl.embedding_trainer_state", "atnet_rl.config", "atnet_rl.transforms.time_feature",
    "atnet_rl.agents.reward_sources", "atnet_rl.agents.actor_critic",
    "atnet_rl.agents.expert_video", "atnet_rl.agents.policy_evaluation",
    "atnet_rl.agents.population", "atnet_rl.agents.worker",
}


def test_the_modules_with_examples_are_collected():
    assert WITH_EXAMPLES <= set(MODULES)


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # examples that write files write them here
    module = importlib.import_module(name)
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.failed == 0, f"{result.failed} of {result.attempted} examples of {name} failed"
    assert result.attempted > 0 or name not in WITH_EXAMPLES, f"{name} lost its examples"
