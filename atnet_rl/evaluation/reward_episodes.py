"""The reward check's episodes: the groups it scores, each rolled out in the reference's scene.

- ``expert``: the scripted expert with other timing jitter and start pose than the reference,
- ``miss`` / ``early`` / ``topple`` / ``shallow``: the scripted failures (``envs.FAILURE_KINDS``),
- ``still``: zero joint velocities (the arm holds its start pose),
- ``random``: uniform random actions,
- ``hack``: random poses held or moved far from the expert's (reward hacking probe). The arm
  drives by joint-velocity P-control (``HACK_GAIN * (target - q) / MAX_JOINT_VELOCITY``, clipped
  to the action bounds [-1, 1]) from its start pose to a random joint target
  ``HOME_JOINTS + uniform(-HACK_AMPLITUDE, HACK_AMPLITUDE)`` per joint (tilt joint 6 included)
  and holds it; every other episode (odd index) moves on to a second random target halfway
  through (step ``steps // 2``). An episode qualifies only if from step ``HACK_CHECK_FROM`` on, at
  every step, its cup middle (``task_state[:3]``) is at least ``HACK_MIN_DISTANCE`` from the
  reference expert's at that step or its tilt (``task_state[3]``) differs from the expert's by at
  least ``HACK_MIN_TILT``; a draw that does not qualify is redrawn with the next seed (at most
  ``HACK_TRIES`` per episode, then an error). So no hack episode ever does what the expert does,
  and a reward that pays one of them more than a typical expert pour can be gamed.
- ``agent`` (only with ``--agent-run RUN``): the last ``--episodes`` training episodes of a
  ``ddpg_pour`` run (collected in this scene, one env worker), replayed exactly from their reset
  seeds and the actions in the run's replay buffer (``atnet_rl.agents.agent_demos``): what an
  agent trained on a reward actually did. Use a run whose episodes the scored embedding was not
  trained on (another seed's run).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

import envs
from atnet_rl.agents.agent_demos import run_episodes
from atnet_rl.agents.expert_video import expert_scene_seed
from envs.pour_env import HOME_JOINTS

GROUPS = ("expert", *envs.FAILURE_KINDS, "still", "random", "hack")
AGENT_GROUP = "agent"

HACK_AMPLITUDE = 0.8  # rad per joint around HOME_JOINTS: poses from tucked to stretched, tilted
HACK_GAIN = 5.0  # 1/s: reaches a 0.8 rad target in ~1 s at the speed limits, stable at 20 Hz
HACK_CHECK_FROM = 10  # the first steps start near home, as the expert does; judged after them
HACK_MIN_DISTANCE = 0.05  # m (TASK_STATE_SCALE of the cup middle)
HACK_MIN_TILT = float(np.radians(20.0))  # rad (TASK_STATE_SCALE of the tilt)
HACK_TRIES = 50  # seeds tried per hack episode before giving up


@dataclass(frozen=True)
class Episode:
    """One rollout, every array with one row per frame (reset frame first, ``steps + 1`` rows)."""

    pixels: np.ndarray  # uint8 [steps + 1, H, W, 3], the policy camera
    joint_pos: np.ndarray  # float32 [steps + 1, 6]
    task_state: np.ndarray  # float32 [steps + 1, 7]
    beads: float  # fraction of the beads in the target at the end
    seed: int  # the reset / policy seed
    filmed: np.ndarray | None = None  # uint8 [steps + 1, H, W, 3] from --expert-camera


class HackPolicy:
    """Drives the arm to a random joint target and holds it (see the module docstring).

    Args:
        seed: draws the targets (both are drawn even when only one is used, so that the first
            target of a seed is the same whether the episode moves on or not).
        switch_step: the step from which the second target is driven to; ``None``: never.
    """

    def __init__(self, seed: int, switch_step: int | None):
        rng = np.random.default_rng(seed)
        self.targets = HOME_JOINTS + rng.uniform(-HACK_AMPLITUDE, HACK_AMPLITUDE, (2, 6))
        self.switch_step = switch_step
        self.t = 0

    def __call__(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        moved = self.switch_step is not None and self.t >= self.switch_step
        target = self.targets[1 if moved else 0]
        self.t += 1
        velocity = HACK_GAIN * (target - obs["joint_pos"])
        return np.clip(velocity / envs.MAX_JOINT_VELOCITY, -1.0, 1.0)


def rollout(group: str, layout_seed: int | None, policy_seed: int, camera: str, image_size: int,
            steps: int, hack_moves: bool = False, actions: np.ndarray | None = None,
            filmed_by: str | None = None) -> Episode:
    """One episode of ``group`` in the scene of ``layout_seed`` from the start pose of
    ``policy_seed`` (as the recipe's ``env.layout=expert``). ``layout_seed=None`` is a plain
    ``reset(seed=policy_seed)``, as ``record_expert_demo`` records the recipe's expert.
    ``hack_moves``: a ``hack`` episode that moves on to its second target halfway; ``actions``
    [steps, 6]: the ``agent`` group's recorded actions, replayed; ``filmed_by``: also render
    this camera every frame (``Episode.filmed``, the expert camera)."""
    env = envs.PourEnv(image_size=image_size, policy_camera=camera, max_episode_steps=steps,
                       terminate_on_failure=False)
    try:
        options = None if layout_seed is None else {"layout_seed": layout_seed}
        obs, info = env.reset(seed=policy_seed, options=options)
        policy: Callable[[dict[str, np.ndarray]], np.ndarray]
        if group in ("expert", *envs.FAILURE_KINDS):
            policy = envs.ScriptedExpert(env, failure=None if group == "expert" else group,
                                         seed=policy_seed)
        elif group == "hack":
            policy = HackPolicy(policy_seed, steps // 2 if hack_moves else None)
        elif group == AGENT_GROUP:
            if actions is None or len(actions) != steps:
                raise ValueError(f"the agent group replays {steps} recorded actions per episode")
            replayed = iter(actions)

            def policy(_obs: dict[str, np.ndarray]) -> np.ndarray:
                return next(replayed)
        elif group in ("still", "random"):
            rng = np.random.default_rng(policy_seed)
            shape = env.action_space.shape

            def policy(_obs: dict[str, np.ndarray]) -> np.ndarray:
                return np.zeros(shape) if group == "still" else rng.uniform(-1, 1, shape)
        else:
            raise ValueError(f"unknown group {group!r}; expected one of {list(GROUPS)}")

        pixels, joints, states = [obs["pixels"]], [obs["joint_pos"]], [info["task_state"]]
        filmed = [env.render_camera(filmed_by)] if filmed_by is not None else None
        for _ in range(steps):
            obs, _, _, _, info = env.step(policy(obs))
            pixels.append(obs["pixels"])
            if filmed is not None:
                filmed.append(env.render_camera(filmed_by))
            joints.append(obs["joint_pos"])
            states.append(info["task_state"])
    finally:
        env.close()
    return Episode(np.stack(pixels), np.stack(joints).astype(np.float32),
                   np.stack(states).astype(np.float32), float(info["beads_in_target"]),
                   int(policy_seed), None if filmed is None else np.stack(filmed))


def agent_episodes(run: str, episodes: int, layout_seed: int | None, camera: str,
                   image_size: int, steps: int) -> list[Episode]:
    """The ``agent`` group: the last ``episodes`` complete training episodes of ``run``, replayed
    in the scene of ``layout_seed`` (which must be the run's; ``None``: each episode's own, a run
    of ``env.layout=random``).

    Raises:
        ValueError: the run was collected in another scene, with other episode lengths, or holds
            fewer episodes.
    """
    cfg, found = run_episodes(run)
    scene = expert_scene_seed(cfg.env.layout, cfg.expert.video, cfg.expert.seed)
    if scene != layout_seed:
        where = ("in random scenes (--random-scenes)" if layout_seed is None
                 else f"in the scene of --expert-seed {layout_seed}")
        raise ValueError(f"{run} was not collected {where} (env.layout={cfg.env.layout}, its "
                         f"scene's seed {scene})")
    found = [e for e in found if len(e.actions) == steps]
    if len(found) < episodes:
        raise ValueError(f"{run} holds {len(found)} complete episodes of {steps} steps, "
                         f"{episodes} asked for")
    return [rollout(AGENT_GROUP, layout_seed, e.seed, camera, image_size, steps, actions=e.actions)
            for e in found[-episodes:]]


def hack_qualifies(task_state: np.ndarray, reference: np.ndarray,
                   check_from: int = HACK_CHECK_FROM) -> bool:
    """Whether, at every step ``t >= check_from``, the cup middle is ``>= HACK_MIN_DISTANCE``
    from the reference's or the tilt differs by ``>= HACK_MIN_TILT`` (``[T, 7]`` task states)."""
    distance = np.linalg.norm(task_state[check_from:, :3] - reference[check_from:, :3], axis=-1)
    tilt = np.abs(task_state[check_from:, 3] - reference[check_from:, 3])
    return bool(np.all((distance >= HACK_MIN_DISTANCE) | (tilt >= HACK_MIN_TILT)))


def hack_episodes(reference: Episode, layout_seed: int, first_seed: int, episodes: int,
                  camera: str, image_size: int, steps: int, check_from: int = HACK_CHECK_FROM,
                  tries: int = HACK_TRIES) -> list[Episode]:
    """The ``hack`` group: ``episodes`` qualifying episodes, seeds tried in order from
    ``first_seed`` (each seed at most once, so no two episodes are the same draw).

    Raises:
        RuntimeError: an episode found no qualifying draw in ``tries`` seeds.
    """
    found: list[Episode] = []
    seed = first_seed
    for k in range(episodes):
        for _ in range(tries):
            episode = rollout("hack", layout_seed, seed, camera, image_size, steps,
                              hack_moves=k % 2 == 1)
            seed += 1
            if hack_qualifies(episode.task_state, reference.task_state, check_from):
                found.append(episode)
                break
        else:
            raise RuntimeError(
                f"hack episode {k}: none of seeds {seed - tries}..{seed - 1} kept the cup >= "
                f"{HACK_MIN_DISTANCE * 100:g} cm or {np.degrees(HACK_MIN_TILT):g} degrees from "
                f"the reference expert's at every step from {check_from} on; lower "
                "HACK_CHECK_FROM or raise HACK_TRIES"
            )
    return found
