# DDPG on the pour world with an AT-Net (or TCN) expert-alignment reward (paper Section II-C).
# Every key is overridable: `python recipes/ddpg_pour.py collector.total_frames=2000 seed=3`;
# `preset=paper` applies the `presets.paper` block below (then the other overrides).
# Defaults: the whole pipeline on the CPU, two agents and 40000 frames; preset=single: one agent,
# 20000 frames. What each measured, and on which machine: docs/results.md.

seed: 0                     # seeds torch, numpy, the envs, the collector and the embedding trainer
num_threads: 1              # torch intra-op threads (DDPG and the embedding trainer); 0: torch's default
compare: false              # true: also run the same job with the TCN embedding; one figure for both

run:
  root: runs/ddpg_pour      # runs land in <root>/<name>/ (and <root>/<name>_tcn in compare mode)
  name: default             # run name; re-running with the same name resumes or reuses it
  checkpoint_every_frames: 2000  # write the agent checkpoint every so many collected frames

env:
  image_size: 64            # policy camera resolution in px; must equal the embedding's image size
  policy_camera: third_person_0  # a SEEN third-person camera (envs.SEEN_CAMERAS) the agent sees
  num_beads: 30             # beads in the source cup
  max_episode_steps: 80     # steps per episode (StepCounter truncates); the scripted pour is done by ~70
  layout: expert            # expert: every episode in the expert video's scene (robot base, target cup),
                            # from a start pose jittered per episode (so eval episodes differ);
                            # random: a new random layout per episode (harder, paper's dataset)
  terminate_on_failure: false  # true: end an episode when the target topples or the cup leaves the
                            # workspace; off because the all-negative reward would pay for ending early
  embedding_device: cpu     # where the embedding networks run (state, reward, the expert video, the
                            # evaluations, in every process): cpu | cuda | cuda:N | auto (cuda when
                            # available). The learner stays on the CPU: its small MLPs are bound by
                            # per-update overhead, not arithmetic. Other devices give other bits
  fuse_embeddings: true     # true: the state's network and the reward ensemble's members (AT-Nets of one
                            # architecture) embed each frame in one forward (grouped convolutions, batch
                            # norm folded in): the same embeddings up to float rounding (a run's episodes
                            # then differ as under any change of rounding); false: one network after the other

state:
  time_feature: true        # t / max_episode_steps in the agent's state: the reward is indexed by time
                            # (expert frame t), so without it the MDP is not Markov (Pardo et al. 2018);
                            # false: the paper's state exactly (embedding, joint angles, joint velocities)
  time_frequencies: 4       # also sin/cos(pi k t/T), k = 1..K, in the state: a sharp function of time is
                            # easier to fit from a Fourier encoding than from t/T alone (0: t/T only)
  target_cup: false         # true: the source cup's middle from the target cup's centre (x, y in m, as a cup
                            # detector would give it) in the agent's state, beyond the paper: where the
                            # target is when the scene changes per episode (env.layout=random)

demos:
  root: runs/datasets/ddpg_pour  # where the embedding's demo dataset is recorded (reused when present)
  preset: null              # a named envs.make_dataset preset (default | paper); null: the counts below
  counts:                   # demos per split when preset is null (this recipe's small dataset)
    train: 24               # expert pours, third-person cameras round-robin over the seen set
    train_failed: 6         # failed pours (miss, early, topple, shallow) added to train
    val: 4                  # expert pours for the embedding's early stopping
    test: 0                 # not needed by this recipe (recipes/evaluate_embedding.py uses them)
    test_unseen: 0          # idem, unseen cameras
    train_play: 24          # play demos (random and perturbed-expert motions, half each) added to train:
                            # poses an agent visits, embedded by what they look like
  workers: 2                # processes recording demos

embedding:
  architecture: atnet       # atnet (AT-Net) or tcn (multi-view TCN baseline)
  train: false              # false: an architecture with a shipped checkpoint (atnet_rl.assets: AT-Net,
                            # trained on these demos plus 48 agent demos) starts
                            # from it; true: train one here from the demos below (no agent demos). An
                            # architecture that ships none is trained here.
  checkpoints:              # your own embedding checkpoints; null: the shipped one or one trained here
    atnet: null             # an ATNet checkpoint (best.pt of atnet_rl.embedding_trainer) at env.image_size
    tcn: null               # a TCN checkpoint, for embedding.architecture=tcn or compare=true
  config_dir: recipes/configs/embedding  # train_embedding configs (base.yaml + atnet.yaml / tcn.yaml); relative to the repo
  output_root: runs/train_embedding  # embedding runs land in <output_root>/ddpg_pour_<arch>_<px>px_seed<seed>/
  iterations: 6000          # embedding training iterations (train.max_iterations; early stopping may end sooner)
  eval_every: 250           # validation alignment error every so many iterations (train.eval_every)
  sequences_per_batch: 8    # demos per training batch (data.sequences_per_batch; null: the trainer's 2). The
                            # N-pair loss takes the batch's other pairs as negatives: from 8 demos some are at
                            # the same moment, so the embedding must tell pours apart by tilt and beads
  steps_per_sequence: 4     # time steps per demo in a batch (data.steps_per_sequence; null: the trainer's 16)
  paper_preset: false       # true: the embedding trainer's preset=paper (Inception-v3 at 299 px)
  pretrained: null          # local backbone weights file (e.g. ImageNet Inception-v3); never downloaded
  overrides: []             # extra key=value overrides for the embedding trainer's config
  shipped: auto             # which shipped embeddings (the run's and the reward ensemble's) a run without
                            # embedding.checkpoints starts from: one_view (trained on demos seen by one
                            # third-person camera each) | multi_view (those fine-tuned on the same episodes
                            # seen by three) | multi_scene (those fine-tuned with the successful demos of
                            # one time step as positives, whatever their scene) | auto: multi_scene with
                            # env.layout=random, else multi_view when the expert is filmed from another
                            # camera than the agent's (expert.camera, or your expert.video), else one_view

expert:
  video: null               # your own expert video (file or demo dir); null: record one. A demo dir whose
                            # meta.json names its reset seed may keep its scene (env.layout=expert)
  camera: null              # the camera the recorded expert is filmed from (envs.CAMERAS: first_person, a
                            # seen or an unseen third-person camera); null: env.policy_camera. The agent's
                            # camera does not change
  seed: 10007               # seed of the recorded expert demo (not used by the demo dataset)
  failure: null             # record a failed expert instead: miss | early | topple | shallow
  fps: null                 # frame rate of expert.video (null: the container's); resampled to the env's 20 Hz

reward:
  source: embedding         # embedding: the paper's -||E_env(t) - E_expert(t)||; joints: the expert demo's
                            # joint angles; state: its task state (cup position and tilt, bead fractions).
                            # joints and state are ceilings (a perfect embedding) and need a recorded expert
  ensemble: null            # other embedding checkpoints (beyond the paper): R_t = min over the run's embedding
                            # and these of each one's reward of the policy camera, so a pose is paid only as
                            # much as the embedding it fools least says (reward hacking must fool them all).
                            # null: the shipped members (atnet_rl.assets.SHIPPED_ENSEMBLE) where the reward is
                            # the shipped embedding's alone (not with compare=true), none
                            # otherwise; []: none, the paper's reward. Every backend: a multi_sync / ray
                            # collector process embeds with its own copy of each member
  scale: 0.1                # R_t = -scale * ||E_env(t) - E_expert(t)|| (a factor, no unit)
  window: 0                 # forgive +-window steps of timing error (0: the paper's rule)
  normalize: true           # divide by the expert's mean step distance: a constant factor (same optimum
                            # as the paper's reward) that brings rewards to O(1) whatever the embedding's scale

buffer:
  capacity: 100000          # transitions (embeddings + joints, no frames: ~0.5 kB each)
  batch_size: 256           # sampled transitions per update, the newest ones included (CER)
  alpha: 0.3                # priority exponent; DDPGLoss writes td_error = delta^2, so 0.3 ~ |delta|^0.6
  beta: 0.4                 # importance-sampling exponent
  eps: 1.0e-6               # added to the priority so none is zero

loss:
  kind: ddpg                # ddpg (the paper's) | td3 (two critics, target action noise, delayed actor)
  policy_noise: 0.2         # td3: std of the noise on the target action
  noise_clip: 0.5           # td3: that noise is clipped to +-noise_clip
  policy_delay: 2           # td3: one actor update every so many critic updates
  gamma: 0.99               # discount (paper)
  n_steps: 3                # n-step TD targets, in env steps (1: DDPG's one-step target); the value
                            # estimator discounts by gamma^n_steps
  loss_function: l2         # critic regression loss: l2 | l1 | smooth_l1
  target_update_eps: 0.995  # SoftUpdate: target <- eps * target + (1 - eps) * online
  bootstrap_time_limit: true  # true: TorchRL's rule, a time-out bootstraps from the last observation;
                            # false: the episode's last step ends the task, no value after it (Pardo et
                            # al. 2018)

network:
  hidden_sizes: [256, 256]  # actor and critic MLP widths
  activation: relu          # relu | tanh | elu
  layer_norm: false         # LayerNorm after every hidden layer of actor and critic

exploration:
  kind: ou                  # ou (Ornstein-Uhlenbeck, the DDPG paper's) | gaussian
  sigma: 0.3                # noise scale at the start (actions live in [-1, 1])
  sigma_end: 0.05           # noise scale once annealed
  annealing_frames: 10000   # frames to anneal over
  theta: 0.15               # OU mean reversion
  dt: 0.01                  # OU time step per env step (TorchRL's default: a slow random walk from 0 at each
                            # reset); 1.0: the per-step process, stationary std sigma / sqrt(2 theta)

population:                 # beyond the paper: several agents in one run (atnet_rl.agents.population)
  size: 2                   # actor-critic pairs learning side by side from one replay buffer, each collecting
                            # every size-th collector batch with the exploration noise above; every evaluation
                            # scores each, and the kept actor is the best of any. 1: the plain DDPG run (the
                            # paper's). Costs size x the updates and the evaluations, not more frames
collector:
  backend: single           # single: TorchRL's Collector in this process; pipelined: the same in a second process,
                            # one batch ahead (it collects the next batch while this process learns, with the
                            # weights learned up to the last one); multi_sync: its MultiSyncCollector,
                            # num_collectors processes each with its own env and embedding network; ray: its
                            # RayCollector, the same on a Ray cluster (pip install -e ".[distributed]")
  total_frames: 40000       # env frames to collect (500 episodes of 80 steps, 250 per agent)
  frames_per_batch: 80      # frames per collector batch (per iteration of the training loop), all collectors
                            # together; a multiple of num_workers * num_collectors
  init_random_frames: 1000  # uniformly random actions first
  num_workers: 1            # >1: ParallelEnv workers per collector (single: the embedding runs once, outside them)
  num_collectors: 1         # multi_sync / ray: collector processes (Ray actors); single: must be 1
  ray:                      # backend=ray only
    address: null           # host:port of a running cluster's head (`ray start --head` prints it); null: start
                            # a local cluster from this process, stopped when collection ends
    num_cpus: null          # CPUs of that local cluster (null: all of this machine's); each collector actor
                            # reserves num_workers of them
    sync_timeout_s: 600     # seconds the learner and the actors wait for each other in the weight sync (joining
                            # it while the actors start, and each transfer); raise it on a busy machine or cluster

optim:
  lr_actor: 3.0e-4          # Adam learning rate of the actor
  lr_critic: 1.0e-3         # Adam learning rate of the critic
  weight_decay: 0.0         # Adam weight decay (both)
  utd_ratio: 0.25           # gradient updates per collected frame (with batches of 256: 64 transitions
                            # sampled per frame and member, as 0.5 on 128, in 1.6x less learning time)
  max_grad_norm: 10.0       # gradient clipping (0: off)
  lr_decay_to: 1.0          # both learning rates fall along a half cosine to this fraction of their
                            # start values by the last update (1: constant)

logger:
  use_wandb: true           # mirror metrics.csv to wandb (offline unless logged in; WANDB_MODE=disabled: off)
  project: atnet-rl         # wandb project
  reward_window: 10         # moving-average window of the reward curve, in episodes

eval:
  episodes: 10              # deterministic episodes of each evaluation during training (same start poses)
  every_frames: 2000        # evaluate every so many frames (0: only at the end)
  background: true          # run those evaluations in a second process while training goes on (the same
                            # numbers; the learner waits only if one is not done by the next); false: in the
                            # learner's process
  batched: true             # true: an evaluation's episodes step together, one pour world per episode in the
                            # evaluating process (a SerialEnv of `episodes` worlds, the networks at that batch
                            # size): the same start poses, each step's numbers up to float rounding (which
                            # a whole closed-loop episode can grow, as any change of rounding does); false:
                            # one episode after the other in one world
  keep_best: true           # the final evaluation uses the kept actor, chosen by evaluation score (the
                            # agent's own reward; the beads are not looked at) among every population
                            # member's (keep_tolerance); false: member 0's last actor
  keep_tolerance: 0.01      # keep the newest actor whose evaluation return was within this fraction of the
                            # best so far (0: the best one): of actors that pour alike, the one a little
                            # ahead on these start poses need not be ahead on others; the later learned longer
  final_episodes: 10        # deterministic episodes of the final evaluation, from other start poses
  success_threshold: 0.7    # bead fraction for an episode to count as a successful pour
  video_fps: 20             # frame rate of the side-by-side video

presets:
  single:                   # one agent (population.size=1, the plain DDPG run), 20000 frames
    population:
      size: 1
    collector:
      total_frames: 20000
    run:
      name: single
  paper:                    # the paper's scale: GPU or a long night
    num_threads: 0
    population:
      size: 1               # the paper's one DDPG agent
    env:
      image_size: 299
      embedding_device: auto  # Inception-v3 at 299 px: the embedding nets on a GPU when torch sees one
    demos:
      root: runs/datasets/pour_paper
      preset: paper
    embedding:
      iterations: 60000
      eval_every: 1500
      sequences_per_batch: null  # the paper preset's batches
      steps_per_sequence: null
      paper_preset: true
      pretrained: weights/inception_v3_google.pth  # ImageNet Inception-v3, a local file you provide
    collector:
      total_frames: 320000  # 4000 episodes of 80 steps (Fig. 5)
      init_random_frames: 10000
    exploration:
      annealing_frames: 200000
    optim:
      utd_ratio: 1.0
    eval:
      final_episodes: 20
      every_frames: 20000
    run:
      name: paper
      checkpoint_every_frames: 20000
