"""DDPG learns to pour by imitating one expert video through an AT-Net embedding (paper II-C).

    python recipes/ddpg_pour.py                        # the whole pipeline, ~15 min on 2 CPU cores
    python recipes/ddpg_pour.py collector.total_frames=4000 seed=1
    python recipes/ddpg_pour.py compare=true           # AT-Net vs TCN, same seed and budget
    python recipes/ddpg_pour.py preset=paper           # the paper's scale (GPU / a long night)
    python recipes/ddpg_pour.py expert.video=my_pour.mp4   # imitate your own video

The config is ``recipes/configs/ddpg_pour.yaml`` (one block per component, every key
commented). Stages, each reused when its output is already under ``runs/``:

1. demos: a multi-view demo dataset (``envs.make_dataset``) for the embedding.
2. expert: one expert video from the agent's (seen) policy camera, recorded with a seed the
   dataset does not use, so the embedding never trained on it.
3. embedding: AT-Net (or TCN) trained on the demos (``atnet_rl.train.train_embedding``).
4. DDPG: the loop below, TorchRL throughout: ``Collector`` -> prioritised combined replay ->
   ``DDPGLoss`` -> ``SoftUpdate``; state = (embedding, joint angles, joint velocities),
   reward = -||E_env(t) - E_expert(t)||, gamma = 0.99.
5. evaluation: deterministic rollouts, ``eval.json``, the reward curve (Fig. 5), a side-by-side
   video of the agent and the expert.

Outputs of a run, in ``runs/ddpg_pour/<run.name>/`` (in compare mode ``<run.name>/atnet/`` and
``<run.name>/tcn/`` plus ``comparison.{md,json}`` and ``reward_curves.png`` in ``<run.name>/``):
``config.yaml``, ``metrics.csv``, ``reward_curve.png``, ``eval.json``, ``eval_side_by_side.mp4``,
``checkpoint.pt`` (+ ``replay_buffer_<frames>/``), ``throughput.json``. A killed run resumes from
``checkpoint.pt`` when started again with the same ``run.name``.
"""

from __future__ import annotations

import json
import shutil
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from omegaconf import DictConfig
from torchrl.collectors import Collector
from torchrl.objectives import DDPGLoss, SoftUpdate

from atnet_rl import viz
from atnet_rl.agents import (
    NOT_FOR_BUFFER,
    ExpertVideo,
    ForwardTimer,
    StageTimer,
    evaluate_policy,
    format_seconds,
    load_expert_video,
    load_training_state,
    make_actor,
    make_critic,
    make_exploration_policy,
    make_pour_env,
    peak_memory_bytes,
    record_expert_demo,
    save_training_state,
    write_side_by_side_video,
)
from atnet_rl.config import ConfigError, load_config, save_config, to_dict
from atnet_rl.logging import RunLogger
from atnet_rl.nets import EmbeddingNet, load_embedding_net
from atnet_rl.replay import make_replay_buffer
from atnet_rl.train import load_embedding_config, train_embedding
from atnet_rl.transforms import ATNetEmbedding, ExpertAlignmentReward

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "recipes" / "configs" / "ddpg_pour.yaml"
ARCHITECTURES = {"atnet": "ATNet", "tcn": "TCN"}  # config name -> checkpoint "architecture"
LABELS = {"atnet": "AT-Net", "tcn": "TCN"}
CHECKPOINT = "checkpoint.pt"


class EmbeddingMismatchError(ValueError):
    """The embedding checkpoint does not fit the env (image size) or the asked architecture."""


# -- inputs, checked before any work ---------------------------------------------------------------


def check_embedding(net: EmbeddingNet, architecture: str, image_size: int, source: str) -> None:
    """Raises :class:`EmbeddingMismatchError` unless ``net`` is ``architecture`` at that size."""
    if type(net).__name__ != ARCHITECTURES[architecture]:
        raise EmbeddingMismatchError(
            f"{source} holds a {type(net).__name__} embedding, expected "
            f"{ARCHITECTURES[architecture]} (embedding.architecture={architecture})"
        )
    if net.image_size != image_size:
        raise EmbeddingMismatchError(
            f"{source} was trained on {net.image_size} px images but the env camera renders "
            f"{image_size} px (env.image_size={image_size}); use a checkpoint trained at "
            f"{image_size} px or set env.image_size={net.image_size}"
        )


def check_inputs(cfg: DictConfig, architectures: Sequence[str]) -> ExpertVideo | None:
    """Every user input that can be wrong, checked before demos, training or anything else.

    Returns:
        The user's expert video when ``expert.video`` is set (read and checked), else None.
    """
    import envs

    for name in architectures:
        if name not in ARCHITECTURES:
            raise ConfigError(
                f"embedding.architecture must be one of {sorted(ARCHITECTURES)}, got {name!r}"
            )
    if cfg.env.policy_camera not in envs.SEEN_CAMERAS:
        raise ConfigError(
            f"env.policy_camera={cfg.env.policy_camera!r} is not a seen third-person camera; "
            f"expected one of {envs.SEEN_CAMERAS} (the paper's expert is seen in training)"
        )
    if cfg.env.layout not in ("expert", "random"):
        raise ConfigError(f"env.layout must be 'expert' or 'random', got {cfg.env.layout!r}")
    if cfg.env.layout == "expert" and cfg.expert.video is not None:
        raise ConfigError(
            "env.layout=expert starts every episode in the scene of the recorded expert; with "
            "your own expert.video the scene is unknown: set env.layout=random"
        )
    if cfg.collector.frames_per_batch % cfg.collector.num_workers:
        raise ConfigError(
            f"collector.frames_per_batch={cfg.collector.frames_per_batch} must be a multiple of "
            f"collector.num_workers={cfg.collector.num_workers}"
        )
    for name in architectures:
        path = cfg.embedding.checkpoints[name]
        if path is not None:
            if not Path(path).is_file():
                raise FileNotFoundError(f"embedding.checkpoints.{name}={path} does not exist")
            check_embedding(load_embedding_net(path), name, int(cfg.env.image_size), str(path))
    if cfg.expert.video is None:
        return None
    return load_expert_video(cfg.expert.video, int(cfg.env.max_episode_steps))


# -- stages 1-3: demos, expert video, embedding ----------------------------------------------------


def ensure_demos(cfg: DictConfig) -> Path:
    """Stage 1: the embedding's demo dataset; demos already there are kept (envs.make_dataset).

    Demos are as long as the agent's episodes and hold as many beads.
    """
    import envs
    from envs.recording import DatasetPreset

    preset = cfg.demos.preset
    if preset is None:
        # make_dataset takes a DatasetPreset as well as a preset name (envs.recording).
        preset = DatasetPreset(**{k: int(v) for k, v in cfg.demos.counts.items()})
    root = envs.make_dataset(
        cfg.demos.root,
        preset=preset,
        seed=int(cfg.seed),
        image_size=int(cfg.env.image_size),
        workers=int(cfg.demos.workers),
        num_beads=int(cfg.env.num_beads),
        max_episode_steps=int(cfg.env.max_episode_steps),
    )
    return Path(root)


def dataset_seeds(root: Path) -> set[int]:
    """The reset seeds of every demo of the dataset (from their meta.json)."""
    seeds = set()
    for meta in root.glob("*/*/meta.json"):
        seed = json.loads(meta.read_text()).get("seed")
        if seed is not None:
            seeds.add(int(seed))
    return seeds


def ensure_expert(cfg: DictConfig, dataset: Path, user_video: ExpertVideo | None) -> ExpertVideo:
    """Stage 2: the expert video (the user's, or one recorded from the policy camera)."""
    steps, size = int(cfg.env.max_episode_steps), int(cfg.env.image_size)
    if user_video is not None:
        return load_expert_video(user_video.source, steps, image_size=size)
    seed = int(cfg.expert.seed)
    if seed in dataset_seeds(dataset):
        raise ConfigError(
            f"expert.seed={seed} is the seed of a demo in {dataset}: the expert video must be one "
            "the embedding never trained on; pick another expert.seed"
        )
    failure = cfg.expert.failure
    name = f"seed{seed}_{cfg.env.policy_camera}_{size}px_{steps}steps_{failure or 'success'}"
    directory = Path(cfg.run.root) / "experts" / name
    if not (directory / "meta.json").is_file():
        record_expert_demo(
            directory, seed, str(cfg.env.policy_camera), size, int(cfg.env.num_beads), steps,
            failure=failure,
        )
    return load_expert_video(directory, steps, image_size=size)


def ensure_embedding(cfg: DictConfig, architecture: str, dataset: Path) -> Path:
    """Stage 3: the embedding checkpoint: the given one, or trained (and reused) here."""
    given = cfg.embedding.checkpoints[architecture]
    if given is not None:
        return Path(given)
    size = int(cfg.env.image_size)
    overrides = [
        f"seed={cfg.seed}",
        f"run.root={cfg.embedding.output_root}",
        f"run.name=ddpg_pour_{architecture}_{size}px_seed{cfg.seed}",
        f"data.root={dataset}",
        f"embedding.image_size={size}",
        f"train.max_iterations={cfg.embedding.iterations}",
        f"train.eval_every={cfg.embedding.eval_every}",
        f"train.num_threads={cfg.num_threads}",
        f"logger.wandb={cfg.logger.use_wandb}",
        *(["preset=paper"] if cfg.embedding.paper_preset else []),
        *([f"embedding.pretrained={cfg.embedding.pretrained}"] if cfg.embedding.pretrained else []),
        *cfg.embedding.overrides,
    ]
    embed_cfg = load_embedding_config(ROOT / cfg.embedding.config_dir, architecture, overrides)
    result = train_embedding(embed_cfg)
    net = load_embedding_net(result.best_checkpoint)
    check_embedding(net, architecture, size, str(result.best_checkpoint))
    return Path(result.best_checkpoint)


# -- stage 4: DDPG ---------------------------------------------------------------------------------


def train_ddpg(
    cfg: DictConfig, embedding_checkpoint: Path, expert: ExpertVideo, run_dir: Path
) -> dict[str, Any]:
    """Trains and evaluates one DDPG agent; resumes from ``run_dir/checkpoint.pt`` if present."""
    run_dir.mkdir(parents=True, exist_ok=True)
    save_config(cfg, run_dir / "config.yaml")
    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed)
    timer = StageTimer()

    # The embedding network serves the train env, the eval env and the expert trajectory.
    net = load_embedding_net(embedding_checkpoint).eval()
    expert_trajectory = ExpertAlignmentReward.from_frames(
        expert.frames, ATNetEmbedding(net)
    ).expert
    layout_seed = int(cfg.expert.seed) if cfg.env.layout == "expert" else None
    env_kwargs = dict(
        image_size=int(cfg.env.image_size),
        policy_camera=str(cfg.env.policy_camera),
        num_beads=int(cfg.env.num_beads),
        max_episode_steps=int(cfg.env.max_episode_steps),
        layout_seed=layout_seed,
        terminate_on_failure=bool(cfg.env.terminate_on_failure),
        reward_scale=float(cfg.reward.scale),
        reward_window=int(cfg.reward.window),
        reward_normalize=bool(cfg.reward.normalize),
    )
    # Pixels are dropped by the embedding transform: the buffer holds embeddings and joints.
    train_env = make_pour_env(
        ATNetEmbedding(net), expert_trajectory, num_workers=int(cfg.collector.num_workers),
        **env_kwargs,
    )
    eval_env = make_pour_env(
        ATNetEmbedding(net, keep_pixels=True), expert_trajectory, num_workers=1, **env_kwargs
    )
    eval_env.set_seed(int(cfg.seed) + 1_000_003)
    embed_time = ForwardTimer(net)

    # Actor and critic on the paper's state: (embedding, joint angles, joint velocities).
    action_spec = train_env.action_spec_unbatched
    observation_dim = train_env.observation_spec["observation"].shape[-1]
    actor = make_actor(observation_dim, action_spec, cfg.network.hidden_sizes,
                       cfg.network.activation)
    critic = make_critic(observation_dim, action_spec.shape[-1], cfg.network.hidden_sizes,
                         cfg.network.activation)
    policy = make_exploration_policy(
        actor, action_spec, kind=str(cfg.exploration.kind), sigma=float(cfg.exploration.sigma),
        sigma_end=float(cfg.exploration.sigma_end),
        annealing_frames=int(cfg.exploration.annealing_frames),
        theta=float(cfg.exploration.theta),
    )

    loss = DDPGLoss(actor, critic, loss_function=str(cfg.loss.loss_function),
                    delay_actor=True, delay_value=True)
    loss.make_value_estimator(gamma=float(cfg.loss.gamma))
    target_update = SoftUpdate(loss, eps=float(cfg.loss.target_update_eps))
    optim_actor = torch.optim.Adam(
        loss.actor_network_params.flatten_keys().values(), lr=float(cfg.optim.lr_actor),
        weight_decay=float(cfg.optim.weight_decay),
    )
    optim_critic = torch.optim.Adam(
        loss.value_network_params.flatten_keys().values(), lr=float(cfg.optim.lr_critic),
        weight_decay=float(cfg.optim.weight_decay),
    )

    buffer = make_replay_buffer(
        capacity=int(cfg.buffer.capacity), batch_size=int(cfg.buffer.batch_size),
        alpha=float(cfg.buffer.alpha), beta=float(cfg.buffer.beta), eps=float(cfg.buffer.eps),
        num_envs=int(cfg.collector.num_workers),
    )

    # Resume: everything the loop below changes comes back from the checkpoint.
    frames, updates, episodes, start_frames = 0, 0, [], 0
    checkpoint_path = run_dir / CHECKPOINT
    if checkpoint_path.is_file():
        state = load_training_state(checkpoint_path)
        loss.load_state_dict(state["loss"])
        policy[-1].load_state_dict(state["exploration"])
        optim_actor.load_state_dict(state["optim_actor"])
        optim_critic.load_state_dict(state["optim_critic"])
        buffer.loads(run_dir / state["replay_buffer"])
        torch.set_rng_state(state["torch_rng"])
        timer.load_state_dict(state["timer"])
        frames, updates, episodes = state["frames"], state["updates"], list(state["episodes"])
        start_frames = frames
        print(f"{run_dir}: resuming from {checkpoint_path} at {frames} frames, {updates} updates")
    logger = RunLogger(
        run_dir, project=str(cfg.logger.project), config=to_dict(cfg),
        use_wandb=bool(cfg.logger.use_wandb), resume_step=frames if start_frames else None,
    )

    def checkpoint() -> None:
        buffer_dir = f"replay_buffer_{frames}"
        partial = run_dir / f".{buffer_dir}.partial"
        shutil.rmtree(partial, ignore_errors=True)
        buffer.dumps(partial)
        shutil.rmtree(run_dir / buffer_dir, ignore_errors=True)
        partial.rename(run_dir / buffer_dir)
        save_training_state(
            checkpoint_path, loss=loss.state_dict(), exploration=policy[-1].state_dict(),
            optim_actor=optim_actor.state_dict(), optim_critic=optim_critic.state_dict(),
            replay_buffer=buffer_dir, torch_rng=torch.get_rng_state(), timer=timer.state_dict(),
            frames=frames, updates=updates, episodes=episodes,
        )
        for old in run_dir.glob("replay_buffer_*"):  # only after the new checkpoint points away
            if old.name != buffer_dir:
                shutil.rmtree(old)

    total_frames = int(cfg.collector.total_frames)
    frames_per_batch = int(cfg.collector.frames_per_batch)
    init_random = max(int(cfg.collector.init_random_frames) - frames, 0)
    updates_per_batch = max(int(round(float(cfg.optim.utd_ratio) * frames_per_batch)), 1)
    collector = None
    if frames < total_frames:
        collector = Collector(
            train_env, policy, frames_per_batch=frames_per_batch,
            total_frames=total_frames - frames, init_random_frames=init_random or None,
        )
        collector.set_seed(int(cfg.seed) + frames)

    # The training loop: collect a batch, store it, learn from the buffer, log, checkpoint.
    next_checkpoint = frames + int(cfg.run.checkpoint_every_frames)
    next_eval = frames + int(cfg.eval.every_frames) if int(cfg.eval.every_frames) else None
    progress = _progress(total_frames, frames)
    collect_start, embed_start = time.perf_counter(), embed_time.seconds
    for data in collector or ():
        timer.add("collect", time.perf_counter() - collect_start)
        timer.add("embedding", embed_time.seconds - embed_start)
        render = float(data["next", "render_s"].sum())
        timer.add("render", render)
        timer.add("physics", float(data["next", "step_s"].sum()) - render)
        policy[-1].step(data.numel())
        collector.update_policy_weights_()
        frames += data.numel()
        progress.update(data.numel())

        done = data["next", "done"].squeeze(-1)
        for reward, beads in zip(data["next", "episode_reward"][done].squeeze(-1).tolist(),
                                 data["next", "beads_in_target"][done].tolist(), strict=True):
            episodes.append({"frames": frames, "reward": reward, "beads_in_target": beads})
            logger.log({"episode": len(episodes), "episode_reward": reward,
                        "episode_beads_in_target": beads}, step=frames)
        buffer.extend(data.reshape(-1).exclude(*NOT_FOR_BUFFER,
                                               *[("next", key) for key in NOT_FOR_BUFFER]))

        metrics: dict[str, float] = {}
        if frames >= int(cfg.collector.init_random_frames):
            with timer.stage("learning"):
                value_losses, actor_losses = [], []
                for _ in range(updates_per_batch):
                    batch = buffer.sample()
                    value_loss, _ = loss.loss_value(batch)  # writes "td_error" into batch
                    optim_critic.zero_grad()
                    value_loss.backward()
                    _clip(optim_critic, float(cfg.optim.max_grad_norm))
                    optim_critic.step()
                    actor_loss, _ = loss.loss_actor(batch)
                    optim_actor.zero_grad()
                    actor_loss.backward()
                    _clip(optim_actor, float(cfg.optim.max_grad_norm))
                    optim_actor.step()
                    target_update.step()
                    buffer.update_tensordict_priority(batch)
                    value_losses.append(value_loss.item())
                    actor_losses.append(actor_loss.item())
                updates += updates_per_batch
            metrics.update(loss_value=float(np.mean(value_losses)),
                           loss_actor=float(np.mean(actor_losses)), updates=updates)
        if episodes:
            metrics["reward_moving_average"] = float(np.mean(
                [e["reward"] for e in episodes[-int(cfg.logger.reward_window):]]))
        metrics["frames_per_second"] = frames / max(
            timer.seconds.get("collect", 0.0) + timer.seconds.get("learning", 0.0), 1e-9)
        if next_eval is not None and frames >= next_eval:
            with timer.stage("eval"):
                result = evaluate_policy(eval_env, actor, 1, int(cfg.env.max_episode_steps),
                                         expert.joint_pos, float(cfg.eval.success_threshold),
                                         keep_frames=False)
            metrics.update(eval_return=result.returns[0], eval_beads=result.beads_in_target[0])
            next_eval += int(cfg.eval.every_frames)
        logger.log(metrics, step=frames)
        if frames >= next_checkpoint:
            checkpoint()
            next_checkpoint += int(cfg.run.checkpoint_every_frames)
        collect_start, embed_start = time.perf_counter(), embed_time.seconds
    progress.close()
    if collector is not None:
        collector.shutdown()
        checkpoint()
    train_env.close(raise_if_closed=False)

    # Stage 5: deterministic evaluation, eval.json, Fig. 5, the side-by-side video.
    embed_time.remove()
    with timer.stage("eval"):
        result = evaluate_policy(
            eval_env, actor, int(cfg.eval.episodes), int(cfg.env.max_episode_steps),
            expert.joint_pos, float(cfg.eval.success_threshold),
        )
    eval_env.close()
    summary = {
        **result.summary(),
        "architecture": LABELS[_architecture_of(net)],
        "embedding_checkpoint": str(embedding_checkpoint),
        "expert_video": str(expert.source),
        "frames": frames,
        "updates": updates,
        "train_episodes": len(episodes),
    }
    _write_json(run_dir / "eval.json", summary)
    rewards = [e["reward"] for e in episodes]
    outputs = {"run_dir": run_dir, "eval": run_dir / "eval.json",
               "metrics": run_dir / "metrics.csv", "checkpoint": checkpoint_path}
    if rewards:
        outputs["reward_curve"] = viz.reward_curve_figure(
            {summary["architecture"]: rewards}, run_dir / "reward_curve.png",
            window=int(cfg.logger.reward_window),
            title=f"DDPG on the pour world ({summary['architecture']} reward)",
        )
    outputs["video"] = write_side_by_side_video(
        result.frames, expert.frames, run_dir / "eval_side_by_side.mp4",
        fps=float(cfg.eval.video_fps),
    )
    logger.log({"eval_mean_return": summary["mean_return"],
                "eval_success_rate": summary["success_rate"]}, step=frames)
    logger.close()
    throughput = _throughput(timer, frames)
    _write_json(run_dir / "throughput.json", throughput)
    return {**outputs, "summary": summary, "episodes": episodes, "throughput": throughput}


def _clip(optimizer: torch.optim.Optimizer, max_norm: float) -> None:
    if max_norm > 0:
        params = [p for group in optimizer.param_groups for p in group["params"]]
        torch.nn.utils.clip_grad_norm_(params, max_norm)


def _architecture_of(net: EmbeddingNet) -> str:
    return next(k for k, v in ARCHITECTURES.items() if v == type(net).__name__)


def _progress(total: int, done: int):
    import tqdm

    return tqdm.tqdm(total=total, initial=done, desc="ddpg frames", unit="frame")


def _write_json(path: Path, obj: Any) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(obj, indent=2, default=str) + "\n")
    tmp.replace(path)


def _throughput(timer: StageTimer, frames: int) -> dict[str, float]:
    """Frames per second and where the DDPG time went (seconds, over all resumes)."""
    s = timer.seconds
    collect = s.get("collect", 0.0)
    env_side = s.get("render", 0.0) + s.get("physics", 0.0) + s.get("embedding", 0.0)
    return {
        "frames": frames,
        "collect_s": collect,
        "render_s": s.get("render", 0.0),
        "physics_s": s.get("physics", 0.0),
        "embedding_s": s.get("embedding", 0.0),
        # policy forward, transforms, TorchRL bookkeeping (negative with parallel workers,
        # whose render/physics times add up across processes)
        "collect_other_s": collect - env_side,
        "learning_s": s.get("learning", 0.0),
        "eval_s": s.get("eval", 0.0),
        "env_frames_per_second": frames / collect if collect else 0.0,
        "frames_per_second_with_learning": (
            frames / (collect + s.get("learning", 0.0)) if collect else 0.0
        ),
    }


# -- the whole job ---------------------------------------------------------------------------------


def main(overrides: Sequence[str] = (), config_path: str | Path = CONFIG) -> dict[str, Any]:
    """Runs the pipeline the config describes; returns the paths and numbers it produced."""
    cfg = load_config(config_path, list(overrides))
    architectures = ["atnet", "tcn"] if cfg.compare else [str(cfg.embedding.architecture)]
    user_video = check_inputs(cfg, architectures)
    if int(cfg.num_threads) > 0:
        torch.set_num_threads(int(cfg.num_threads))
    stages = StageTimer()
    started = time.perf_counter()

    with stages.stage("demos"):
        dataset = ensure_demos(cfg)
    with stages.stage("expert"):
        expert = ensure_expert(cfg, dataset, user_video)
    base = Path(cfg.run.root) / str(cfg.run.name)
    runs = {}
    for name in architectures:
        with stages.stage(f"embedding_{name}"):
            embedding = ensure_embedding(cfg, name, dataset)
        with stages.stage(f"ddpg_{name}"):
            runs[name] = train_ddpg(cfg, embedding, expert, base / name if cfg.compare else base)

    result: dict[str, Any] = {"runs": runs, "stages": stages.seconds}
    if cfg.compare:
        result["comparison"] = write_comparison(base, runs, int(cfg.logger.reward_window))
    result["wall_time_s"] = time.perf_counter() - started
    result["peak_memory"] = peak_memory_bytes()
    print_report(result)
    return result


def write_comparison(base: Path, runs: dict[str, dict[str, Any]], window: int) -> dict[str, Path]:
    """Both reward curves on one figure, both eval.json side by side (markdown and JSON)."""
    curves = {LABELS[k]: [e["reward"] for e in r["episodes"]] for k, r in runs.items()}
    figure = viz.reward_curve_figure(
        {k: v for k, v in curves.items() if v}, base / "reward_curves.png", window=window,
        title="DDPG accumulated reward: AT-Net vs TCN (same seed, budget, expert video)",
    )
    table = {LABELS[k]: r["summary"] for k, r in runs.items()}
    _write_json(base / "comparison.json", table)
    rows = [
        ("mean return", "mean_return", "{:.3f}"),
        ("mean beads in target", "mean_beads_in_target", "{:.3f}"),
        ("success rate (>= threshold)", "success_rate", "{:.2f}"),
        ("mean joint distance to expert (rad)", "mean_joint_distance", "{:.3f}"),
        ("last moving-average train reward", None, "{:.3f}"),
        ("training frames", "frames", "{}"),
    ]
    names = list(table)
    lines = ["| metric | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
    for label, key, fmt in rows:
        cells = []
        for name in names:
            if key is None:
                values = curves[name][-window:]
                value = float(np.mean(values)) if values else None
            else:
                value = table[name][key]
            cells.append("n/a" if value is None else fmt.format(value))
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    (base / "comparison.md").write_text("\n".join(lines) + "\n")
    return {"figure": figure, "json": base / "comparison.json", "markdown": base / "comparison.md"}


def print_report(result: dict[str, Any]) -> None:
    """Where the results are, the numbers, and where the time went."""
    print("\n== ddpg_pour ==")
    for stage, seconds in result["stages"].items():
        print(f"  stage {stage:<18} {format_seconds(seconds)}")
    print(f"  total               {format_seconds(result['wall_time_s'])}")
    for name, run in result["runs"].items():
        s, t = run["summary"], run["throughput"]
        print(f"\n[{LABELS[name]}] {run['run_dir']}")
        print(f"  eval: mean return {s['mean_return']:.3f}, beads in target "
              f"{s['mean_beads_in_target']:.2f}, success rate {s['success_rate']:.2f}, joint "
              f"distance {s['mean_joint_distance']}")
        print(f"  throughput: {t['env_frames_per_second']:.1f} env frames/s "
              f"({t['frames_per_second_with_learning']:.1f} with learning); render "
              f"{format_seconds(t['render_s'])}, physics {format_seconds(t['physics_s'])}, "
              f"embedding {format_seconds(t['embedding_s'])}, other collection "
              f"{format_seconds(t['collect_other_s'])}, learning {format_seconds(t['learning_s'])}")
        for key in ("eval", "metrics", "reward_curve", "video", "checkpoint"):
            if key in run:
                print(f"  {key:<13} {run[key]}")
    if "comparison" in result:
        print("\ncomparison: " + ", ".join(str(p) for p in result["comparison"].values()))
    peak = result["peak_memory"]
    print(f"\npeak memory: {peak['self'] / 2**30:.2f} GiB (this process), "
          f"{peak['largest_child'] / 2**30:.2f} GiB (largest child process)")


if __name__ == "__main__":
    main(sys.argv[1:])
