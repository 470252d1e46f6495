"""``collector.backend``: the recipe on TorchRL's MultiSyncCollector and on its RayCollector (a
local Ray cluster that the test starts and stops), the learner's weights in the collector
workers, a resumed ``multi_sync`` run, a collector process's reward ensemble, and the backend's
input checks before any work.

Every run collects two 24-frame batches with two collector processes (one 12-step episode each
per batch), so ``check_outputs`` of the recipe's own tests holds for every backend.
"""

import copy
import functools
import pickle
import socket
import sys
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from test_ddpg_recipe import CONFIG, ROOT, STEPS, check_outputs, eval_numbers, run_recipe, tiny
from torchrl.envs import GymEnv
from torchrl.envs.utils import step_mdp

from atnet_rl.agents import (
    NOT_FOR_BUFFER,
    PipelinedCollector,
    RayCluster,
    load_training_state,
    make_collector,
    strip_for_buffer,
)
from atnet_rl.agents.collectors import SYNC_TIMEOUT_ENV
from atnet_rl.config import ConfigError, load_config
from atnet_rl.ddpg_recipe.config import DDPGConfig
from atnet_rl.ddpg_recipe.factories import (
    make_agent,
    make_buffer,
    make_cluster,
    make_envs,
    make_population,
)
from atnet_rl.ddpg_recipe.stages import check_inputs, dataset_seeds, ensure_embedding, ensure_expert
from atnet_rl.files import torch_save
from atnet_rl.nets import ATNet
from atnet_rl.transforms import ATNetEmbedding, FusedEmbedding

BATCH = 2 * STEPS
TWO_COLLECTORS = ("collector.num_collectors=2", f"collector.frames_per_batch={BATCH}",
                  "reward.source=joints")


def collector_of(shared: Path, backend: str, *extra: str):
    """The recipe's collector for ``backend`` in this process, with its policy, learner and
    buffer."""
    cfg = load_config(CONFIG, tiny(shared, shared / "runs", f"collector.backend={backend}",
                                   *TWO_COLLECTORS, *extra), schema=DDPGConfig)
    expert = ensure_expert(cfg, dataset_seeds(shared / "demos"), None)
    checkpoint = ensure_embedding(cfg, "atnet", shared / "demos", ROOT / cfg.embedding.config_dir)
    envs = make_envs(cfg, checkpoint, expert)
    train_env, eval_env = envs.train, envs.eval
    actor, policy, learner = make_agent(cfg, eval_env)
    eval_env.close(raise_if_closed=False)
    collector = make_collector(train_env, policy, BATCH, 4 * BATCH, 0, backend=backend,
                               cluster=make_cluster(cfg))
    return collector, actor, policy, learner, make_buffer(cfg)[0]


def check_workers_follow_the_learner(collector, actor, policy, learner, buffer) -> None:
    """After a batch and two DDPG updates on it (and the noise's annealing), every worker's
    policy holds exactly the learner's weights once ``update_policy_weights_()`` has run."""
    buffer.extend(strip_for_buffer(next(iter(collector)), NOT_FOR_BUFFER))
    before = TensorDict.from_module(actor).clone()
    learner.update(buffer, 2)
    policy[-1].step(1000)
    collector.update_policy_weights_()
    learned = learner.loss.actor_network_params
    assert (TensorDict.from_module(actor) == learned).all()  # the actor the policy runs
    assert not (before == learned).all()
    workers = collector.map_fn("policy.state_dict")
    assert len(workers) == 2
    for worker in workers:
        assert worker.keys() == policy.state_dict().keys()
        for key, value in policy.state_dict().items():
            assert torch.equal(worker[key], value), key


def test_multi_sync_workers_hold_the_learners_weights(shared):
    collector, *agent = collector_of(shared, "multi_sync")
    try:
        check_workers_follow_the_learner(collector, *agent)
    finally:
        collector.shutdown()


def test_multi_sync_workers_run_the_population_member_whose_turn_it_is(shared):
    cfg = load_config(CONFIG, tiny(shared, shared / "runs", "collector.backend=multi_sync",
                                   *TWO_COLLECTORS, "population.size=2"), schema=DDPGConfig)
    expert = ensure_expert(cfg, dataset_seeds(shared / "demos"), None)
    checkpoint = ensure_embedding(cfg, "atnet", shared / "demos", ROOT / cfg.embedding.config_dir)
    envs = make_envs(cfg, checkpoint, expert)
    population = make_population(cfg, envs.eval)
    envs.eval.close(raise_if_closed=False)
    collector = make_collector(envs.train, population.policy, BATCH, 4 * BATCH, 0,
                               backend="multi_sync", cluster=make_cluster(cfg))
    try:
        for member in (1, 0):
            population.collect_with(member)
            collector.update_policy_weights_()
            own = population.actors[member].state_dict()
            for worker in collector.map_fn("policy.state_dict"):
                assert all(torch.equal(worker[f"module.0.{key}"], value)
                           for key, value in own.items())
    finally:
        collector.shutdown()


@pytest.mark.slow
def test_multi_sync_writes_every_output_and_resumes(shared, tmp_path):
    multi = ("collector.backend=multi_sync", *TWO_COLLECTORS, "run.name=ms")
    run_recipe(*tiny(shared, tmp_path, *multi, f"collector.total_frames={BATCH}"))
    half = load_training_state(tmp_path / "ms" / "checkpoint.pt")
    assert half["progress"]["frames"] == BATCH and half["learner"]["updates"] == BATCH // 2
    out = run_recipe(*tiny(shared, tmp_path, *multi))
    assert f"resuming from {tmp_path / 'ms' / 'checkpoint.pt'} at {BATCH} frames" in out.stdout
    check_outputs(tmp_path / "ms", out.stdout)
    whole = load_training_state(tmp_path / "ms" / "checkpoint.pt")
    assert whole["progress"]["episodes"][:2] == half["progress"]["episodes"]
    assert len(whole["progress"]["episodes"]) == 4


def rewards_of(env, actions: torch.Tensor) -> torch.Tensor:
    td = env.reset()
    rewards = []
    for action in actions:
        td = env.step(td.set("action", action))
        rewards.append(td["next", "reward"])
        td = step_mdp(td)
    env.close()
    return torch.cat(rewards)


def test_a_collector_process_pays_the_reward_ensembles_worst_case(shared, tmp_path):
    """The first collector process's env (its factory pickled and called here, as the process
    receives and calls it) pays, step by step, exactly what the single backend's env pays for
    the same actions: the worst case of the run's embedding's reward and the member's, at most
    the run's alone."""
    torch_save(ATNet(backbone="small", image_size=32).checkpoint(), tmp_path / "member.pt")
    envs, expert = {}, None
    for backend in ("single", "multi_sync"):
        cfg = load_config(CONFIG, tiny(shared, shared / "runs", f"collector.backend={backend}",
                                       f"collector.num_collectors={1 + (backend != 'single')}",
                                       f"collector.frames_per_batch={BATCH}"),
                          schema=DDPGConfig)
        expert = expert or ensure_expert(cfg, dataset_seeds(shared / "demos"), None)
        checkpoint = ensure_embedding(cfg, "atnet", shared / "demos",
                                      ROOT / cfg.embedding.config_dir)
        envs[backend] = make_envs(cfg, checkpoint, expert, ensemble=[tmp_path / "member.pt"])
    for built in envs.values():
        built.eval.close(raise_if_closed=False)
    plain_envs = make_envs(cfg, checkpoint, expert)
    plain_envs.eval.close(raise_if_closed=False)
    plain = plain_envs.train[0]()
    actions = torch.rand(STEPS, 6, generator=torch.Generator().manual_seed(0)) * 2 - 1
    single = rewards_of(envs["single"].train, actions)
    worker = rewards_of(pickle.loads(pickle.dumps(envs["multi_sync"].train[0]))(), actions)
    assert torch.equal(worker, single)
    alone = rewards_of(plain, actions)
    # at most the run's alone, up to the fused forward's float rounding (env.fuse_embeddings),
    # which the normalisation by this small untrained net's expert step distance magnifies
    torch.testing.assert_close(torch.minimum(worker, alone), worker, rtol=1e-4, atol=1e-4)
    assert (worker < alone - 1e-3).any()


def embeddings_of(env) -> list[ATNetEmbedding | FusedEmbedding]:
    return [t for t in env.transform if isinstance(t, ATNetEmbedding | FusedEmbedding)]


def networks_in(transform: ATNetEmbedding | FusedEmbedding) -> int:
    return transform.model.num_nets if isinstance(transform, FusedEmbedding) else 1


def test_every_embedding_network_runs_on_the_configured_device(shared, tmp_path):
    """``env.embedding_device`` pins the state's and the ensemble's networks, in this process's
    envs and in the envs the factories build in other processes, whose ensemble networks are
    CPU copies (pickled, not shared)."""
    torch_save(ATNet(backbone="small", image_size=32).checkpoint(), tmp_path / "member.pt")
    cfg = load_config(CONFIG, tiny(shared, shared / "runs", "env.embedding_device=auto"),
                      schema=DDPGConfig)
    check_inputs(cfg, ["atnet"])
    expert = ensure_expert(cfg, dataset_seeds(shared / "demos"), None)
    checkpoint = ensure_embedding(cfg, "atnet", shared / "demos", ROOT / cfg.embedding.config_dir)
    envs = make_envs(cfg, checkpoint, expert, ensemble=[tmp_path / "member.pt"])
    expected = torch.device("cuda:0" if torch.cuda.is_available() else "cpu")
    elsewhere = envs.eval_factory()
    for env in (envs.train, envs.eval, elsewhere):
        transforms = embeddings_of(env)
        assert sum(map(networks_in, transforms)) == 2
        assert all(t.device == expected for t in transforms)
        assert all(p.device == expected for t in transforms
                   for p in (*t.model.parameters(), *t.model.buffers()))
    assert envs.eval_factory.keywords["device"] == str(expected)
    (here, _), = envs.eval_factory.keywords["reward_ensemble"]
    assert here is not embeddings_of(envs.eval)[0].model
    assert all(p.device.type == "cpu" for p in here.parameters())
    for env in (envs.train, envs.eval, elsewhere):
        env.close(raise_if_closed=False)  # the batched eval env was never started


@pytest.mark.parametrize(("override", "horizon"), [("true", None), ("false", STEPS)])
def test_the_time_limit_rule_reaches_the_learner(shared, override, horizon):
    cfg = load_config(CONFIG, tiny(shared, shared / "runs",
                                   f"loss.bootstrap_time_limit={override}"), schema=DDPGConfig)
    expert = ensure_expert(cfg, dataset_seeds(shared / "demos"), None)
    checkpoint = ensure_embedding(cfg, "atnet", shared / "demos", ROOT / cfg.embedding.config_dir)
    envs = make_envs(cfg, checkpoint, expert)
    try:
        assert make_agent(cfg, envs.eval)[2].horizon == horizon
    finally:
        envs.eval.close(raise_if_closed=False)
        envs.train.close()


@pytest.mark.slow
def test_ray_backend_on_a_local_cluster(shared, tmp_path):
    """One Ray start for the whole file: the backend's own local cluster (``address=null``)
    serves the weight check in this process, then the recipe joins it by its address."""
    import ray

    collector, *agent = collector_of(shared, "ray", "collector.ray.num_cpus=4",
                                     "collector.ray.sync_timeout_s=321")
    try:
        check_workers_follow_the_learner(collector, *agent)
        # every worker process waits as long as the key says (TorchRL's own is 60 s)
        in_worker = ray.remote(lambda: __import__("torchrl.weight_update._ray", fromlist=["_"])
                               ._DIST_TIMEOUT.total_seconds())
        assert ray.get(in_worker.remote()) == 321.0
        address = ray.get_runtime_context().gcs_address
        late = run_recipe(*tiny(shared, tmp_path, "collector.backend=ray", *TWO_COLLECTORS,
                                f"collector.ray.address={address}", "run.name=late",
                                "collector.ray.sync_timeout_s=0.001"), check=False)
        assert late.returncode == 2, late.stderr[-3000:]
        assert late.stderr.splitlines()[-1].startswith(
            "ddpg_pour.py: error: the Ray weight sync timed out after "
            "collector.ray.sync_timeout_s=0.001 s (a busy machine or cluster starts its actors "
            "slowly): raise collector.ray.sync_timeout_s")
        out = run_recipe(*tiny(shared, tmp_path, "collector.backend=ray", *TWO_COLLECTORS,
                               f"collector.ray.address={address}", "run.name=ray"))
    finally:
        collector.shutdown()  # the collector started the cluster: this stops it
    assert not ray.is_initialized()
    check_outputs(tmp_path / "ray", out.stdout)
    # the same worker factories and seeds as multi_sync, synchronous: the same run
    run_recipe(*tiny(shared, tmp_path, "collector.backend=multi_sync", *TWO_COLLECTORS,
                     "run.name=ms"))
    assert eval_numbers(tmp_path / "ray") == eval_numbers(tmp_path / "ms")


PIPELINED = ("collector.backend=pipelined", f"collector.frames_per_batch={STEPS}",
             "reward.source=joints")


def pipelined_batches(shared: Path, before: float, after: float) -> tuple[list, list, list]:
    """Two batches of the pipelined collector running the bare actor (no exploration noise).
    As each batch arrives the actor's weights are multiplied by ``before`` (the collector's
    ``prepare`` of the next batch), the next batch is asked for, and once the batch is handed
    over they are multiplied by ``after``. Returns the batches and the actors as asked for and
    as after."""
    cfg = load_config(CONFIG, tiny(shared, shared / "runs", *PIPELINED), schema=DDPGConfig)
    expert = ensure_expert(cfg, dataset_seeds(shared / "demos"), None)
    checkpoint = ensure_embedding(cfg, "atnet", shared / "demos", ROOT / cfg.embedding.config_dir)
    envs = make_envs(cfg, checkpoint, expert)
    actor = make_agent(cfg, envs.eval)[0]
    envs.eval.close(raise_if_closed=False)
    asked = []

    def prepare(batch: int) -> None:
        if batch == 0:  # the first batch is asked for with the actor as it is
            return
        with torch.no_grad():
            for param in actor.parameters():
                param.mul_(before)
        asked.append(copy.deepcopy(actor))

    collector = make_collector(envs.train, actor, STEPS, 2 * STEPS, 0, backend="pipelined",
                               prepare=prepare)
    # the worker holds a copy: spawning did not move the actor's own tensors to shared memory
    assert not any(param.is_shared() for param in actor.parameters())
    batches, later = [], []
    try:
        for data in collector:  # after the last batch the next weights are kept, not sent
            batches.append(data)
            collector.update_policy_weights_()  # nothing: the next batch was asked for already
            with torch.no_grad():
                for param in actor.parameters():
                    param.mul_(after)
            later.append(copy.deepcopy(actor))
    finally:
        collector.shutdown()
    assert collector.state_dict()["batch"] == 2
    return batches, asked, later


def actions_of(actor, batch):
    with torch.no_grad():
        return actor(batch.select("observation").clone())["action"]


def test_pipelined_collects_each_batch_with_the_weights_it_was_asked_for(shared):
    (first, second), (asked, _), (later, _) = pipelined_batches(shared, 2.0, 0.25)
    # replayed on the whole batch at once: equal to float rounding (the worker acted per step)
    torch.testing.assert_close(second["action"], actions_of(asked, second), rtol=0, atol=1e-6)
    assert not torch.allclose(second["action"], actions_of(later, second), atol=1e-3)
    # what happens to the weights after the request changes nothing; the seeds are the same
    (again, other), _, _ = pipelined_batches(shared, 2.0, 4.0)
    assert torch.equal(again["action"], first["action"])
    assert torch.equal(other["action"], second["action"])


@pytest.mark.slow
def test_pipelined_run_continued_gives_the_uninterrupted_numbers(shared, tmp_path):
    """A run continued with a larger budget collects its next batch with the weights stored
    for it (those the uninterrupted run asked for it with), and ends with the same numbers."""
    run = ("run.name=p", *PIPELINED)
    run_recipe(*tiny(shared, tmp_path / "parts", *run, f"collector.total_frames={2 * STEPS}"))
    half = load_training_state(tmp_path / "parts" / "p" / "checkpoint.pt")
    assert half["collector_in_flight"]["batch"] == 2
    out = run_recipe(*tiny(shared, tmp_path / "parts", *run))
    assert "resuming from" in out.stdout
    check_outputs(tmp_path / "parts" / "p", out.stdout)
    assert "in the collector process" in out.stdout
    run_recipe(*tiny(shared, tmp_path / "whole", *run))
    assert eval_numbers(tmp_path / "parts" / "p") == eval_numbers(tmp_path / "whole" / "p")


def pendulum_actor():
    return TensorDictModule(torch.nn.Linear(3, 1), in_keys=["observation"], out_keys=["action"])


def test_pipelined_refuses_a_stored_batch_of_another_run():
    with pytest.raises(ValueError, match="stored next batch is 3, the run resumes at batch 2"):
        PipelinedCollector(functools.partial(GymEnv, "Pendulum-v1"), pendulum_actor(), 10, 40,
                           0, seed=0, first_batch=2, in_flight={"batch": 3, "weights": {}})


def test_null_address_starts_a_local_cluster_rather_than_joining_one():
    # address=None would make ray.init join RAY_ADDRESS's cluster or one `ray start` runs here
    # and every worker of the job sets the weight sync's timeout (collector.ray.sync_timeout_s)
    hook = {"env_vars": {SYNC_TIMEOUT_ENV: "90.0"},
            "worker_process_setup_hook": "atnet_rl.agents.collectors.set_weight_sync_timeout"}
    assert RayCluster(None, 2, sync_timeout_s=90.0).init_config() == {
        "address": "local", "num_cpus": 2, "include_dashboard": False, "runtime_env": hook}
    assert RayCluster("10.0.0.1:6379", 2, sync_timeout_s=90.0).init_config() == {
        "address": "10.0.0.1:6379", "runtime_env": hook}


# -- input checks: a clear error before any demo or network -----------------------------------


def checked(tmp_path: Path, *extra: str):
    cfg = load_config(CONFIG, tiny(tmp_path, tmp_path, *extra), schema=DDPGConfig)
    return check_inputs(cfg, ["atnet"])


def test_ray_backend_without_ray_names_the_extra(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # what `import ray` meets without Ray
    with pytest.raises(ConfigError, match=r'needs Ray.*pip install -e "\.\[distributed\]"'):
        checked(tmp_path, "collector.backend=ray", *TWO_COLLECTORS)
    assert not (tmp_path / "demos").exists()


def test_ray_address_that_does_not_answer_is_named(tmp_path):
    with socket.socket() as probe:  # a port where nothing listens once the probe is closed
        probe.bind(("127.0.0.1", 0))
        address = f"127.0.0.1:{probe.getsockname()[1]}"
    with pytest.raises(ConfigError, match=f"collector.ray.address={address}: no Ray cluster"):
        checked(tmp_path, "collector.backend=ray", *TWO_COLLECTORS,
                f"collector.ray.address={address}")
    with pytest.raises(ConfigError, match="is not host:port"):
        checked(tmp_path, "collector.backend=ray", *TWO_COLLECTORS,
                "collector.ray.address=headnode")


@pytest.mark.parametrize(("extra", "message"), [
    (("collector.backend=threads",), r"one of \['single', 'pipelined', 'multi_sync', 'ray'\]"),
    (("collector.num_collectors=2",), "needs collector.backend=multi_sync or ray"),
    (("collector.backend=pipelined", "collector.num_collectors=2"),
     "the pipelined backend scales with collector.num_workers"),
    (("collector.backend=multi_sync", "collector.num_collectors=2",
      "collector.frames_per_batch=18", "collector.num_workers=2"),
     "multiple of collector.num_workers=2 times collector.num_collectors=2"),
    (("collector.backend=ray", *TWO_COLLECTORS, "collector.ray.num_cpus=1"),
     "do not fit collector.ray.num_cpus=1"),
])
def test_backend_inputs_are_checked(tmp_path, extra, message):
    with pytest.raises(ConfigError, match=message):
        checked(tmp_path, *extra)
