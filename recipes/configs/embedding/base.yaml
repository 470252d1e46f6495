# Training an embedding net on multi-view videos: AT-Net Att123 on the small backbone at 64 px.
# Used by recipes/train_embedding.py, evaluate_embedding.py and compare_embeddings.py. Layers
# (atnet_rl.config.load_config): this file (or a job file that `extends` it: compare.yaml,
# evaluate.yaml), then `preset=NAME` (the `presets` block below), then a variant file
# (`config=tcn` -> tcn.yaml, holding only what differs from here), then `key=value` overrides
# from the command line. Every key can be overridden.

seed: 0                     # seeds the net's init, the batch sampler (seed + rank) and dropout

run:
  root: runs/train_embedding  # runs land in <root>/<name>/ (config.yaml, metrics.csv, best.pt, last.pt)
  name: atnet               # the run's name; each variant file sets its own
  resume: true              # true: resume an unfinished run found there, reuse a finished one;
                            # false: start over (its checkpoints and metrics are replaced)

data:
  root: runs/datasets/pour  # dataset: <root>/<split>/<name>/view<k>.mp4 (ours, envs.make_dataset)
                            # or <root>/videos/<split>/<name>_view<k>.mov (Multi-view Pouring naming)
  record: default           # the recipes record the pour dataset (envs.make_dataset preset) when
                            # data.root does not exist; null: never record
  train_split: train        # split trained on
  val_split: val            # split for the validation alignment error (early stopping)
  sequences_per_batch: 2    # S: sequences per batch
  steps_per_sequence: 16    # K: time steps per sequence; a batch holds S*K (anchor, positive) pairs
  window: 580               # the K steps come from a window of this many consecutive frames (TCN)
  augment: false            # TCN augmentation (zoom, brightness, saturation) per image; off for
                            # the small net of the CPU budget (docs/results.md says why; preset=paper: on)
  align_successes: false    # ours, beyond the paper: the same K steps in every sequence of a batch,
                            # and the demos whose meta.json says "success": true share one label
                            # per step (atnet_rl.data.TimeContrastiveSampler)
  max_length_diff: 100      # drop sequences whose views differ by more frames than this
  cache_bytes: 1073741824   # decoded frames kept in memory per split (bytes)

embedding:                  # the net; the keys are the ATNet / TCN constructor's arguments
  architecture: ATNet       # ATNet (AT-Net) or TCN (multi-view TCN baseline)
  backbone: small           # small (from scratch, CPU) | inception_v3 (paper) | resnet18
  levels: [1, 2, 3]         # ATNet only: attended levels, [1, 2, 3] = Att123
  normalization: sigmoid    # ATNet only: sigmoid (paper) | softmax (ablation)
  extended: false           # ATNet only: two more conv layers (the "extended" ablation)
  width: null               # ATNet only: channels of the extra conv stages; null: backbone default
  bn_momentum: 0.1          # TCN only: batch-norm momentum; 0.1 (PyTorch's, as AT-Net's layers) for
                            # CPU budgets of ~1000 steps, which the reference's 0.001 averages over;
                            # null: the reference's 0.001 (preset=paper)
  embedding_dim: 32         # embedding width
  image_size: 64            # square input size in px; frames are resized to it
  pretrained: null          # local backbone weights file (e.g. ImageNet Inception-v3); never downloaded
  freeze_backbone: null     # null: frozen iff pretrained weights are given (train from scratch otherwise)

loss:
  reg_lambda: 0.002         # N-pair loss embedding-norm regulariser (TCN reference)
  view_gap: 0.0             # ours, beyond the paper: weight of atnet_rl.losses.view_gap, the distance between
                            # two views of one moment over that between moments (0: the N-pair loss alone)

optim:
  lr: 1.0e-3                # Adam learning rate; 1e-3 for the small backbone from scratch (ours),
                            # the paper preset uses the TCN reference's 1e-4
                            # (weight decay: the net's declared value, on conv/linear weights)

train:
  max_iterations: 2000      # iteration budget (early stopping may end sooner)
  init_from: null           # an embedding checkpoint (same architecture and net config) whose weights
                            # start the net instead of a random init: fine-tuning, e.g. a shipped
                            # embedding on demos with more views each; null: from scratch
  eval_every: 100           # validation alignment error (and last.pt) every so many iterations
  patience: 10              # stop after this many validations without improvement; 0: never
  min_delta: 0.0            # an improvement must lower the validation error by more than this
  log_every: 10             # mean training loss to metrics.csv every so many iterations
  device: auto              # auto (cuda if available) | cpu | cuda | cuda:1
  num_threads: 0            # torch intra-op threads; 0 keeps torch's default
  progress: true            # tqdm progress bar (loss, it/s)

eval:
  batch_size: 128           # images per forward pass when embedding whole videos
  frame_stride: 1           # validation embeds every n-th frame (1: all, the metric's definition)
  max_sequences: 0          # validation uses the first n sequences (0: all)
  seen_split: test          # evaluation: cameras seen in training (alignment, classification)
  unseen_split: test_unseen # evaluation: new camera angles (alignment "unseen"); null: skip
  classification: true      # evaluation: classification error from labels.csv
  attributes: null          # attributes scored; null: every label column but exclude_attributes
  exclude_attributes: [fullness]  # not scored (as in the TCN reference)
  figure_frames: 8          # frames in the alignment-strip figure

logger:
  wandb: true               # mirror metrics to wandb: offline unless logged in or WANDB_MODE is set
  project: atnet-rl         # wandb project

presets:
  paper:                    # the paper's setting (a GPU job): Inception-v3 to Mixed_5d at 299 px
    embedding:
      backbone: inception_v3
      image_size: 299
      pretrained: null      # set embedding.pretrained=/path/to/inception_v3_google.pth (ImageNet)
      bn_momentum: null     # TCN: the reference's 0.001
    data:
      sequences_per_batch: 1  # TCN reference: one sequence, 16 steps, two views (32 images)
      augment: true
    optim:
      lr: 1.0e-4            # TCN reference
    train:
      max_iterations: 250000
      eval_every: 1500
      patience: 20
    eval:
      frame_stride: 1
