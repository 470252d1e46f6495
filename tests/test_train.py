"""The embedding trainer, evaluation and recipes on a tiny synthetic multi-view dataset.

The dataset: a coloured square moving across the frame, seen by two "cameras" that differ in
colours and in the direction of motion; 20 frames of 32 px, labels ``contact`` (second half),
``phase`` (thirds) and ``fullness`` (not scored). Nets are the small backbone at 32 px.
"""

from __future__ import annotations

import csv
import json
import os
import runpy
import socket
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.multiprocessing as mp

from atnet_rl.assets import KEPT_KEYS, ship
from atnet_rl.config import ConfigError
from atnet_rl.data import MultiViewVideos, frames_to_tensor, write_demo
from atnet_rl.embedding_trainer import (
    compare_embeddings,
    load_embedding_config,
    train_embedding,
    training_record,
)
from atnet_rl.embedding_trainer_state import TrainState
from atnet_rl.evaluation import evaluate_checkpoints, iterations_to_reach
from atnet_rl.files import torch_save
from atnet_rl.metrics import alignment_error, classification_error, kendall_tau
from atnet_rl.nets import ATNet, load_embedding_net
from atnet_rl.nets.checkpoint import read_checkpoint
from envs.recording import camera_specs
from envs.scene import rendering

REPO = Path(__file__).resolve().parents[1]
CONFIG_DIR = REPO / "recipes" / "configs" / "embedding"
FRAMES, SIZE = 20, 32
CAMERAS = ["first_person", "third_person_0"]


def synthetic_demo(seed: int, labelled: bool = True) -> tuple[list[np.ndarray], list[dict]]:
    rng = np.random.default_rng(seed)
    top = int(rng.integers(2, SIZE - 10))
    views = []
    for view, (background, square) in enumerate((((20, 20, 60), (220, 60, 60)),
                                                  ((60, 40, 20), (60, 220, 60)))):
        frames = np.empty((FRAMES, SIZE, SIZE, 3), np.uint8)
        frames[:] = background
        for t in range(FRAMES):
            left = 2 + round((SIZE - 12) * t / (FRAMES - 1))
            if view == 1:
                left = SIZE - 8 - left
            frames[t, top : top + 8, left : left + 8] = square
        views.append(frames)
    labels = [
        {"contact": int(t >= FRAMES // 2), "phase": 3 * t // FRAMES, "fullness": t % 2}
        if labelled else {}
        for t in range(FRAMES)
    ]
    return views, labels


@pytest.fixture(scope="session")
def dataset(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("pour")
    counts = {"train": 4, "val": 2, "test": 2, "test_unseen": 2}
    for s, (split, count) in enumerate(counts.items()):
        for i in range(count):
            views, labels = synthetic_demo(10 * s + i)
            write_demo(root / split / f"demo{i}", views, labels,
                       {"cameras": CAMERAS, "camera_specs": camera_specs(CAMERAS),
                        "rendering": rendering(), "seed": 10 * s + i})
    return root


def tiny_config(root: Path, runs: Path, *overrides: str, variant: str | None = None):
    return load_embedding_config(CONFIG_DIR, variant, [
        f"data.root={root}", f"run.root={runs}", "embedding.image_size=32",
        "data.steps_per_sequence=8", "train.eval_every=4", "train.max_iterations=12",
        "train.num_threads=1", "train.progress=false", "logger.wandb=false", *overrides,
    ])


class Recorder:
    """Collects (step, loss); optionally raises KeyboardInterrupt at a step, as a kill would."""

    def __init__(self, interrupt_at: int | None = None):
        self.losses: dict[int, float] = {}
        self.interrupt_at = interrupt_at

    def __call__(self, step: int, loss: float, net) -> None:
        self.losses[step] = loss
        if step == self.interrupt_at:
            raise KeyboardInterrupt


@pytest.fixture(scope="session")
def trained(dataset, tmp_path_factory):
    """One uninterrupted AT-Net run of 12 iterations (losses recorded)."""
    runs = tmp_path_factory.mktemp("runs")
    recorder = Recorder()
    result = train_embedding(tiny_config(dataset, runs), callback=recorder)
    return result, recorder.losses, runs


def test_training_reduces_the_loss(dataset, tmp_path):
    recorder = Recorder()
    cfg = tiny_config(dataset, tmp_path, "train.max_iterations=24", "train.eval_every=24",
                      "data.augment=false")
    result = train_embedding(cfg, callback=recorder)
    losses = [recorder.losses[s] for s in range(1, 25)]
    assert np.mean(losses[-6:]) < np.mean(losses[:6]) - 0.2
    assert result.step == 24 and result.best_step == 24
    assert 0.0 <= result.best_val_error <= 1.0
    assert result.iterations_per_second > 0 and result.peak_memory_mib > 0


def test_align_successes_reaches_the_sampler(dataset, tmp_path):
    """The config key is the sampler's: these demos record no outcome, so it refuses them."""
    with pytest.raises(ValueError, match=r'"success": true, got 0 of 4'):
        train_embedding(tiny_config(dataset, tmp_path, "data.align_successes=true"))


def test_run_directory_holds_config_metrics_and_checkpoints(trained):
    result, losses, _ = trained
    run = result.run_dir
    assert {p.name for p in run.iterdir()} >= {"config.yaml", "metrics.csv", "best.pt", "last.pt"}
    with open(run / "metrics.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    logged = {int(r["step"]): float(r["loss"]) for r in rows if r["loss"]}
    # log_every=10: the mean of steps 1..10, then the rest at the final step.
    assert logged[10] == pytest.approx(np.mean([losses[s] for s in range(1, 11)]))
    assert logged[12] == pytest.approx(np.mean([losses[11], losses[12]]))
    assert [int(r["step"]) for r in rows if r["val_alignment_error"]] == [4, 8, 12]
    last = read_checkpoint(run / "last.pt")
    assert last["step"] == 12 and [h["step"] for h in last["history"]] == [4, 8, 12]
    best = read_checkpoint(run / "best.pt")
    assert best["step"] == result.best_step
    assert best["best_val_error"] == min(h["val_alignment_error"] for h in last["history"])
    assert isinstance(load_embedding_net(run / "best.pt"), ATNet)
    # what the demos' meta.json say of the train split, for the env's checks
    assert best["cameras"] == camera_specs(CAMERAS) and best["demo_seeds"] == [0, 1, 2, 3]
    assert best["rendering"] == rendering()


def test_training_demos_drawn_two_ways_are_refused(tmp_path):
    for i, drawn in enumerate([rendering(), None]):
        views, labels = synthetic_demo(i)
        meta = {"cameras": CAMERAS, "camera_specs": camera_specs(CAMERAS), "seed": i}
        if drawn is not None:
            meta["rendering"] = drawn
        write_demo(tmp_path / "train" / f"demo{i}", views, labels, meta)
    with pytest.raises(ValueError, match="drawn in 2 ways"):
        training_record(MultiViewVideos(tmp_path, split="train"))


def test_shipping_keeps_the_net_and_its_training_record_only(trained, tmp_path):
    result, _, _ = trained
    shipped = ship(result.run_dir / "best.pt", "atnet", tmp_path / "net.pt")
    kept = read_checkpoint(shipped)
    assert "optimizer" not in kept and "rng" not in kept
    assert set(kept) <= set(KEPT_KEYS) and kept["cameras"] == camera_specs(CAMERAS)
    assert kept["rendering"] == rendering()
    original = load_embedding_net(result.run_dir / "best.pt").state_dict()
    for key, value in load_embedding_net(shipped).state_dict().items():
        assert torch.equal(value, original[key])
    with pytest.raises(ValueError, match="not a shipped 'tcn'"):
        ship(result.run_dir / "best.pt", "tcn", tmp_path / "tcn.pt")
    bare = tmp_path / "bare.pt"
    torch_save({**kept, "cameras": {}}, bare)
    with pytest.raises(ValueError, match="names no training cameras"):
        ship(bare, "atnet", tmp_path / "again.pt")


def test_finished_run_is_reused(dataset, trained):
    result, _, runs = trained
    recorder = Recorder()
    again = train_embedding(tiny_config(dataset, runs), callback=recorder)
    assert again.reused and not recorder.losses
    assert again.best_val_error == result.best_val_error and again.step == 12


def test_killed_run_resumes_and_reproduces_the_uninterrupted_losses(dataset, trained):
    result, losses, runs = trained
    cfg = tiny_config(dataset, runs, "run.name=interrupted")
    with pytest.raises(KeyboardInterrupt):
        train_embedding(cfg, callback=Recorder(interrupt_at=10))
    killed = read_checkpoint(runs / "interrupted" / "last.pt")
    assert killed["step"] == 8  # the last checkpoint before the kill at step 10

    recorder = Recorder()
    resumed = train_embedding(cfg, callback=recorder)
    assert sorted(recorder.losses) == [9, 10, 11, 12]
    for step in (9, 10, 11, 12):
        assert recorder.losses[step] == losses[step]
    a = read_checkpoint(result.last_checkpoint)
    b = read_checkpoint(resumed.last_checkpoint)
    assert a["step"] == b["step"] == 12
    for key, value in a["state_dict"].items():
        assert torch.equal(value, b["state_dict"][key]), key
    for pid, state in a["optimizer"]["state"].items():
        for key, value in state.items():
            assert torch.equal(value, b["optimizer"]["state"][pid][key]), (pid, key)
    untimed = [[{k: v for k, v in h.items() if k != "time_s"} for h in c["history"]]
               for c in (a, b)]
    assert untimed[0] == untimed[1]
    with open(resumed.run_dir / "metrics.csv", newline="") as f:
        steps = [int(r["step"]) for r in csv.DictReader(f)]
    assert steps == [4, 8, 10, 12]  # the rows the killed run wrote after step 8 are not kept twice


def test_resume_with_another_architecture_is_refused_before_training(dataset, trained):
    _, _, runs = trained
    recorder = Recorder()
    cfg = tiny_config(dataset, runs, "train.max_iterations=20", "embedding.architecture=TCN")
    with pytest.raises(ValueError, match="holds a ATNet checkpoint but the config asks for TCN"):
        train_embedding(cfg, callback=recorder)
    cfg = tiny_config(dataset, runs, "train.max_iterations=20", "embedding.levels=[1, 2]")
    with pytest.raises(ValueError, match="levels: checkpoint"):
        train_embedding(cfg, callback=recorder)
    assert not recorder.losses


@pytest.mark.parametrize("other", ["demo_seeds", "rendering"])
def test_resume_on_other_demos_is_refused_before_training(dataset, trained, tmp_path, other):
    _, _, runs = trained
    for split in ("train", "val"):  # the same videos, recorded again with other seeds or drawing
        for demo in sorted((dataset / split).iterdir()):
            views, labels = synthetic_demo(int(demo.name[-1]))
            meta = json.loads((demo / "meta.json").read_text())
            if other == "demo_seeds":
                meta["seed"] += 1000
            else:
                meta["rendering"] = {"bead_drawn_radius": 0.001}
            write_demo(tmp_path / split / demo.name, views, labels,
                       {k: meta[k] for k in ("cameras", "camera_specs", "seed", "rendering")})
    recorder = Recorder()
    cfg = tiny_config(tmp_path, runs, "train.max_iterations=20")
    with pytest.raises(ValueError, match=f"other demos than data.root holds now \\(their {other} "):
        train_embedding(cfg, callback=recorder)
    assert not recorder.losses


def test_early_stopping_counts_validations_without_an_improvement_over_min_delta():
    state = TrainState()
    errors = [0.50, 0.45, 0.44, 0.30, 0.29, 0.31]
    improved = [state.record_validation(10 * (k + 1), e, loss=1.0, train_time_s=float(k),
                                        patience=3, min_delta=0.02) for k, e in enumerate(errors)]
    # 0.44 and 0.29 improve by 0.01 only (not more than min_delta); 0.31 is worse.
    assert improved == [True, True, False, True, False, False]
    assert (state.best_step, state.best_val_error, state.evals_since_best) == (40, 0.30, 2)
    assert not state.stopped_early
    state.record_validation(70, 0.285, loss=1.0, train_time_s=6.0, patience=3, min_delta=0.02)
    assert state.stopped_early and state.best_step == 40 and state.step == 70
    never = TrainState()
    for k in range(5):
        never.record_validation(k + 1, 0.5, loss=1.0, train_time_s=0.0, patience=0, min_delta=0.0)
    assert not never.stopped_early and never.evals_since_best == 4


def test_early_stop_ends_the_run_and_best_pt_holds_the_best_validation(dataset, tmp_path):
    weights: dict[int, dict[str, torch.Tensor]] = {}

    def keep(step: int, loss: float, net) -> None:
        weights[step] = {k: v.detach().clone() for k, v in net.state_dict().items()}

    # min_delta=1: no error in [0, 1] improves on the first by more than 1, so with patience 2
    # the validations at 8 and 12 stop the run at 12 of 40 steps, and best.pt is step 4's net.
    cfg = tiny_config(dataset, tmp_path, "train.max_iterations=40", "train.patience=2",
                      "train.min_delta=1.0")
    result = train_embedding(cfg, callback=keep)
    assert result.stopped_early and result.step == 12 and max(weights) == 12
    assert result.best_step == 4 and [h["step"] for h in result.history] == [4, 8, 12]
    assert result.best_val_error == result.history[0]["val_alignment_error"]
    best, last = read_checkpoint(result.best_checkpoint), read_checkpoint(result.last_checkpoint)
    assert best["step"] == 4 and last["step"] == 12 and last["stopped_early"]
    for key, value in best["state_dict"].items():
        assert torch.equal(value, weights[4][key]), key
        assert torch.equal(last["state_dict"][key], weights[12][key]), key
    again = train_embedding(cfg, callback=keep)  # an early-stopped run is finished: reused
    assert again.reused and again.step == 12


def test_bad_data_and_config_raise_before_training(tmp_path):
    (tmp_path / "empty" / "train").mkdir(parents=True)
    (tmp_path / "empty" / "val").mkdir(parents=True)
    recorder = Recorder()
    with pytest.raises(ValueError, match="train"):
        train_embedding(tiny_config(tmp_path / "empty", tmp_path / "runs"), callback=recorder)
    with pytest.raises(ValueError, match=r"no split .train. \(data.train_split\)"):
        train_embedding(tiny_config(tmp_path / "missing", tmp_path / "runs"), callback=recorder)
    assert not recorder.losses and not (tmp_path / "runs").exists()
    with pytest.raises(ConfigError, match="did you mean 'train.max_iterations'"):
        tiny_config(tmp_path, tmp_path, "train.max_iteration=3")
    with pytest.raises(ConfigError, match="no config 'nope'"):
        tiny_config(tmp_path, tmp_path, variant="nope")
    with pytest.raises(ConfigError, match="unknown preset"):
        tiny_config(tmp_path, tmp_path, "preset=laptop")


def test_variants_and_presets_layer_over_the_base():
    tcn = load_embedding_config(CONFIG_DIR, "tcn", ["preset=paper"])
    assert tcn.embedding.architecture == "TCN" and tcn.embedding.backbone == "inception_v3"
    assert tcn.embedding.image_size == 299 and tcn.optim.lr == 1e-4 and tcn.run.name == "tcn"
    resnet = load_embedding_config(CONFIG_DIR, "resnet", ["preset=paper", "seed=3"])
    assert resnet.embedding.backbone == "resnet18" and resnet.seed == 3
    assert list(load_embedding_config(CONFIG_DIR, "att13").embedding.levels) == [1, 3]


@torch.no_grad()
def embed_split(net, root: Path, split: str) -> list[list[torch.Tensor]]:
    """Every view of every sequence of ``split`` through ``net`` in one batch per view."""
    videos = MultiViewVideos(root, split=split, image_size=SIZE)
    return [[net(frames_to_tensor(view)) for view in videos.views(i)] for i in range(len(videos))]


def test_evaluation_writes_tables_and_figures(dataset, trained, tmp_path):
    result, _, _ = trained
    out = tmp_path / "eval"
    main = runpy.run_path(str(REPO / "recipes" / "evaluate_embedding.py"))["main"]
    rows = main([str(result.best_checkpoint), f"data.root={dataset}", f"evaluate.out={out}",
                 "evaluate.device=cpu"])
    (row,) = rows
    assert row["network"] == "atnet" and row["iterations"] == result.best_step
    assert row["parameters"] == result.trainable_parameters
    net = load_embedding_net(result.best_checkpoint).eval()
    seen, unseen = (embed_split(net, dataset, split) for split in ("test", "test_unseen"))
    assert row["alignment_error_seen"] == pytest.approx(alignment_error(seen), abs=1e-12)
    assert row["alignment_error_unseen"] == pytest.approx(alignment_error(unseen), abs=1e-12)
    assert row["kendall_tau_seen"] == pytest.approx(kendall_tau(seen), abs=1e-12)
    per_attribute = row["classification_error_per_attribute"]
    assert sorted(per_attribute) == ["contact", "phase"]  # fullness is not scored
    frames = torch.cat([view for views in seen for view in views])
    ids = torch.arange(len(seen)).repeat_interleave(2 * FRAMES)
    labels = {a: torch.tensor([3 * t // FRAMES if a == "phase" else int(t >= FRAMES // 2)
                               for _ in range(2 * len(seen)) for t in range(FRAMES)])
              for a in ("contact", "phase")}
    expected = classification_error(frames, labels, ids)
    for attribute in ("contact", "phase"):
        assert per_attribute[attribute] == pytest.approx(float(expected[attribute]), abs=1e-12)
    assert row["classification_error"] == pytest.approx(np.mean(list(per_attribute.values())))
    assert json.loads((out / "table.json").read_text()) == rows
    table = (out / "table.md").read_text()
    assert f"| atnet | {result.best_step} |" in table
    assert f"{100 * row['alignment_error_seen']:.2f}%" in table
    for name in ("atnet_attention.png", "atnet_alignment.png", "alignment_by_phase.png"):
        assert (out / name).stat().st_size > 0
    assert len(row["alignment_error_by_phase_seen"]) == 10
    assert row["alignment_error_across_views"] is None  # one third-person view per demo


def test_alignment_across_third_person_views_leaves_the_first_person_one_out(tmp_path):
    from atnet_rl.evaluation.checkpoints import evaluate_checkpoint, third_person_views

    rng = np.random.default_rng(0)
    cameras = ["first_person", "third_person_0", "third_person_7"]
    for i in range(2):
        first = rng.integers(0, 256, (FRAMES, SIZE, SIZE, 3), dtype=np.uint8)
        third = rng.integers(0, 256, (FRAMES, SIZE, SIZE, 3), dtype=np.uint8)
        # both third-person views show the same frames: across them every moment is found
        write_demo(tmp_path / "test" / f"demo{i}", [first, third, third.copy()],
                   [{"contact": 0}] * FRAMES, {"cameras": cameras})
    write_demo(tmp_path / "test" / "two_views", [first, third], [{"contact": 0}] * FRAMES,
               {"cameras": cameras[:2]})
    data = MultiViewVideos(tmp_path, "test", image_size=SIZE)
    net = ATNet(backbone="small", image_size=SIZE).eval()
    embeddings = embed_split(net, tmp_path, "test")
    chosen = third_person_views(data, embeddings)
    assert len(chosen) == 2 and all(len(views) == 2 for views in chosen)
    assert all(torch.equal(a, b) for a, b in chosen)
    net.save(tmp_path / "net.pt")
    row = evaluate_checkpoint(tmp_path / "net.pt", tmp_path, unseen_split=None,
                              classification=False)
    assert row["alignment_error_across_views"] == 0.0
    assert row["alignment_error_seen"] > 0.0  # the first-person view is another picture


def test_evaluation_of_unlabelled_data_refuses_classification(tmp_path):
    for split in ("test", "test_unseen"):
        for i in range(2):
            views, labels = synthetic_demo(i, labelled=False)
            write_demo(tmp_path / "data" / split / f"d{i}", views, labels, {})
    ATNet(image_size=32).save(tmp_path / "net.pt")
    with pytest.raises(ValueError, match="has no labels"):
        evaluate_checkpoints([tmp_path / "net.pt"], tmp_path / "data", tmp_path / "out")
    assert not (tmp_path / "out").exists()
    rows = evaluate_checkpoints([tmp_path / "net.pt"], tmp_path / "data", tmp_path / "out",
                                classification=False)
    assert rows[0]["classification_error"] is None and rows[0]["iterations"] is None


def test_iterations_to_reach():
    history = [{"step": 4, "val_alignment_error": 0.3}, {"step": 8, "val_alignment_error": 0.2}]
    assert iterations_to_reach(history, 0.25) == 8
    assert iterations_to_reach(history, 0.3) == 4
    assert iterations_to_reach(history, 0.1) is None


def test_compare_trains_both_nets_and_writes_the_comparison(dataset, tmp_path):
    result = compare_embeddings(CONFIG_DIR, [
        f"data.root={dataset}", f"compare.root={tmp_path}", "embedding.image_size=32",
        "data.steps_per_sequence=8", "train.eval_every=3", "train.max_iterations=6",
        "train.num_threads=1", "train.progress=false", "logger.wandb=false",
        "eval.figure_frames=3",
    ])
    assert [r["network"] for r in result.rows] == ["atnet", "tcn"]
    out = tmp_path / "default"
    histories = {v: read_checkpoint(out / v / "last.pt")["history"] for v in ("atnet", "tcn")}
    assert result.target == min(h["val_alignment_error"] for h in histories["tcn"])
    for row in result.rows:
        reached = [h["step"] for h in histories[row["network"]]
                   if h["val_alignment_error"] <= result.target]
        assert row["iterations_to_reference"] == (reached[0] if reached else None)
        cell = "not reached" if not reached else str(reached[0])
        assert f"| {row['network']} | {cell} |" in result.markdown
    for name in ("comparison.md", "comparison.json", "table.md", "table.json",
                 "validation_curves.png", "atnet_attention.png", "tcn_alignment.png"):
        assert (out / name).is_file(), name
    assert not (out / "tcn_attention.png").exists()  # TCN has no attention maps
    assert "| atnet |" in result.markdown and "| tcn |" in result.markdown


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _ddp_worker(rank: int, world: int, port: int, root: str, runs: str, out: str) -> None:
    os.environ.update(RANK=str(rank), WORLD_SIZE=str(world), LOCAL_RANK=str(rank),
                      MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), WANDB_MODE="disabled")
    torch.set_num_threads(1)
    first: list[float] = []
    final: dict[str, torch.Tensor] = {}

    def callback(step: int, loss: float, net) -> None:
        if step == 1:
            first.append(loss)
        # Parameters only: batch-norm running statistics are rank 0's at each forward (DDP
        # broadcasts them) but each rank's own batch updates them afterwards.
        final.update({k: v.detach().clone() for k, v in net.named_parameters()})

    cfg = tiny_config(Path(root), Path(runs), "train.max_iterations=3", "train.eval_every=2",
                      "train.device=cpu")
    train_embedding(cfg, callback=callback)
    torch.save({"first_loss": first[0], "state_dict": final}, Path(out) / f"rank{rank}.pt")


def test_distributed_replicas_stay_equal(dataset, tmp_path):
    runs, out = tmp_path / "runs", tmp_path / "out"
    out.mkdir()
    # fork: the children inherit the imported modules instead of importing them again.
    mp.start_processes(_ddp_worker, args=(2, _free_port(), str(dataset), str(runs), str(out)),
                       nprocs=2, start_method="fork")
    r0 = torch.load(out / "rank0.pt", weights_only=True)
    r1 = torch.load(out / "rank1.pt", weights_only=True)
    assert r0["first_loss"] != r1["first_loss"]  # each rank drew its own batch
    for key, value in r0["state_dict"].items():
        assert torch.equal(value, r1["state_dict"][key]), key
    last = read_checkpoint(runs / "atnet" / "last.pt")
    assert last["world_size"] == 2 and last["step"] == 3 and len(last["rng"]) == 2
    for key, value in r0["state_dict"].items():
        assert torch.equal(value, last["state_dict"][key]), key


def test_init_from_starts_the_net_from_a_checkpoints_weights(dataset, trained, tmp_path):
    from atnet_rl.embedding_trainer import EmbeddingTrainer

    result, _, _ = trained
    start = read_checkpoint(result.best_checkpoint)
    start["demo_seeds"] = [*start["demo_seeds"], 999]  # as if it had seen another demo too
    path = tmp_path / "start.pt"
    torch_save(start, path)
    trainer = EmbeddingTrainer(tiny_config(dataset, tmp_path, f"train.init_from={path}"))
    for name, value in trainer.net.state_dict().items():
        assert torch.equal(value, start["state_dict"][name]), name
    fresh = EmbeddingTrainer(tiny_config(dataset, tmp_path / "fresh"))
    assert not all(torch.equal(v, start["state_dict"][k])
                   for k, v in fresh.net.state_dict().items())
    assert trainer.record["demo_seeds"] == sorted({*fresh.record["demo_seeds"], 999})
    assert trainer.record["cameras"] == fresh.record["cameras"]
    tuned = train_embedding(tiny_config(dataset, tmp_path, f"train.init_from={path}",
                                        "run.name=tuned"))
    assert 999 in read_checkpoint(tuned.best_checkpoint)["demo_seeds"]


def test_init_from_another_net_or_no_file_is_refused(dataset, trained, tmp_path):
    from atnet_rl.embedding_trainer import EmbeddingTrainer

    result, _, _ = trained
    with pytest.raises(ValueError, match=r"train.init_from=.* holds another net.*embedding_dim"):
        EmbeddingTrainer(tiny_config(dataset, tmp_path, f"train.init_from={result.best_checkpoint}",
                                     "embedding.embedding_dim=16"))
    with pytest.raises(FileNotFoundError, match="train.init_from=.*nope.pt does not exist"):
        EmbeddingTrainer(tiny_config(dataset, tmp_path, f"train.init_from={tmp_path}/nope.pt"))
