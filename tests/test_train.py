"""The trainer: optimisers, gradients, overfitting, checkpoints, resume, DDP."""

import json
import math
import os
import pickle
import subprocess
import sys
import time

import numpy as np
import pytest
import torch

from sst_core.batches import edge_subset, make_batch
from sst_core.checkpoint import load_checkpoint, read_checkpoint
from sst_core.corpus import SPLITS, Corpus
from sst_core.distributed import gather_objects
from sst_core.errors import InputError
from sst_core.losses import discriminator_loss, generator_losses
from sst_core.metrics import rmse
from sst_core.model import PRESETS, Generator
from sst_core.train import Trainer
from sst_core.train_config import TrainConfig, learning_rate
from sst_core.transfer import run_model


def _config(corpus, out, **overrides) -> TrainConfig:
    values = dict(
        corpus=str(corpus),
        out=str(out),
        preset="tiny",
        steps=6,
        batch=2,
        max_vertices=128,
        warmup=2,
        dist_vertices=64,
        val_every=1000,
        val_triplets=4,
        ckpt_every=1000,
        log_every=1,
        threads=1,  # two threads on a loaded 2-core machine made a step 50x slower
    )
    values.update(overrides)
    return TrainConfig(**values)


def _ids(params) -> set:
    return {id(p) for p in params}


def test_each_optimiser_holds_exactly_its_models_parameters(tiny_corpus, tmp_path):
    t = Trainer(_config(tiny_corpus, tmp_path))
    g_params = [p for group in t.g_opt.param_groups for p in group["params"]]
    d_params = [p for group in t.d_opt.param_groups for p in group["params"]]
    assert _ids(g_params) == _ids(t.generator.parameters())
    assert _ids(d_params) == _ids(t.discriminator.parameters())
    assert len(g_params) == len(list(t.generator.parameters()))  # no duplicates
    assert len(d_params) == len(list(t.discriminator.parameters()))
    assert not _ids(g_params) & _ids(d_params)


def _instance_norm_cancelled_biases(g: Generator) -> set:
    """Biases added right before an instance norm, which removes any per-channel constant.

    Each stage conv feeds a stage norm, each block's ``conv1`` feeds its ``norm2``, and every
    block but the last feeds the next stage conv (then norm) through ``conv2 + conv_s``.
    """
    names = {f"stage_convs.{i}.bias" for i in range(len(g.stage_convs))}
    names |= {f"blocks.{i}.conv1.bias" for i in range(len(g.blocks))}
    for i in range(len(g.blocks) - 1):
        names |= {f"blocks.{i}.conv2.bias", f"blocks.{i}.conv_s.bias"}
    return names


def test_gradient_reaches_every_parameter_of_g_and_d(tiny_corpus, tmp_path):
    t = Trainer(_config(tiny_corpus, tmp_path))
    t.train_step()  # the head starts at zero, which would block every gradient above it
    assert t.generator.head.weight.abs().max() > 0
    source = t.batches
    triplets = t.corpus.sample("train", 2, source.rng)
    batch = make_batch(triplets, source.edges, 128, t.torch_rng, t.device, source.faces)

    t.g_opt.zero_grad(set_to_none=True)
    t.d_opt.zero_grad(set_to_none=True)
    pred = t.g(batch.pose, batch.identity)
    terms = generator_losses(pred, batch, t.d(pred), t.config.weights, 64, t.torch_rng)
    assert set(terms) == {"rec", "edge", "dist", "adv", "total"}
    terms["total"].backward()
    grads = {n: p.grad for n, p in t.generator.named_parameters()}
    assert all(g is not None and torch.isfinite(g).all() for g in grads.values())
    dead = _instance_norm_cancelled_biases(t.generator)
    scale = max(float(g.abs().max()) for g in grads.values())
    for name, grad in grads.items():
        if name in dead:  # exactly zero in exact arithmetic: only rounding noise is left
            assert grad.abs().max() < 1e-4 * scale, name
        else:
            assert grad.abs().max() > 0, name

    t.d_opt.zero_grad(set_to_none=True)
    real = t.d(batch.gt)
    fake = t.d(pred.detach())
    discriminator_loss(real, fake).backward()
    for name, p in t.discriminator.named_parameters():
        assert p.grad is not None and p.grad.abs().max() > 0, name


def test_discriminator_step_leaves_generator_untouched(tiny_corpus, tmp_path):
    t = Trainer(_config(tiny_corpus, tmp_path))
    t.train_step()
    before = {k: v.clone() for k, v in t.generator.state_dict().items()}
    d_before = {k: v.clone() for k, v in t.discriminator.state_dict().items()}
    t.config.lr = 0.0  # a G step that moves nothing; D still learns at d_lr
    t.config.lr_min = 0.0
    terms = t.train_step()
    assert "disc" in terms and "adv" in terms
    for k, v in t.generator.state_dict().items():
        torch.testing.assert_close(v, before[k], rtol=0, atol=0)
    assert any(not torch.equal(v, d_before[k]) for k, v in t.discriminator.state_dict().items())


def test_learning_rate_warms_up_then_decays_to_lr_min():
    cfg = TrainConfig(lr=1e-3, lr_min=1e-5, warmup=10, steps=110)
    assert learning_rate(cfg, 0) == pytest.approx(1e-4)
    assert learning_rate(cfg, 9) == pytest.approx(1e-3)
    assert learning_rate(cfg, 60) == pytest.approx(0.5 * (1e-3 + 1e-5))
    assert learning_rate(cfg, 110) == pytest.approx(1e-5)
    assert learning_rate(cfg, 500) == pytest.approx(1e-5)


def test_edge_subset_reindexes_whole_edges():
    edges = torch.tensor([[0, 1], [1, 2], [2, 3], [3, 4], [4, 0], [5, 6]])
    vertices, sub = edge_subset(edges, 3, torch.Generator().manual_seed(0))
    assert sub.shape == (3, 2)
    original = {tuple(e) for e in edges.tolist()}
    assert {tuple(vertices[e].tolist()) for e in sub} <= original
    assert torch.equal(vertices, torch.unique(vertices))


def test_make_batch_frames_and_normals_come_from_whole_meshes(tiny_corpus):
    from sst_core.frames import canonical_inputs, identity_frame, pose_frame
    from sst_core.geometry import mesh_edges

    corpus = Corpus(tiny_corpus)
    edges, faces = mesh_edges(corpus.faces), torch.as_tensor(corpus.faces)
    triplets = corpus.sample("train", 2, np.random.default_rng(0))
    full = make_batch(triplets, edges, 0, torch.Generator(), "cpu", faces)
    assert full.pose.shape == (2, 615, 6) and full.gt.shape == (2, 615, 3)
    identity = canonical_inputs(triplets.identity, identity_frame(triplets.identity), faces)
    frame = pose_frame(triplets.pose, identity[..., :3])
    torch.testing.assert_close(full.pose, canonical_inputs(triplets.pose, frame, faces))
    torch.testing.assert_close(full.gt, frame.to_canonical(triplets.gt))
    torch.testing.assert_close(full.identity, identity)
    # a subset is those vertices' rows of the whole-mesh inputs, normals included
    sub = make_batch(triplets, edges, 100, torch.Generator().manual_seed(5), "cpu", faces)
    index, _ = edge_subset(edges, 50, torch.Generator().manual_seed(5))
    assert sub.pose.shape[1] <= 100
    torch.testing.assert_close(sub.pose, full.pose[:, index])
    torch.testing.assert_close(sub.identity, full.identity[:, index])
    xyz_only = make_batch(triplets, edges, 0, torch.Generator(), "cpu")
    assert xyz_only.pose.shape == (2, 615, 3)


def test_small_model_overfits_one_triplet_under_2mm(tiny_corpus):
    torch.set_num_threads(1)  # steadier on a shared 2-core machine
    torch.manual_seed(0)
    triplet = Corpus(tiny_corpus).sample("train", 1, np.random.default_rng(0))
    g = Generator(PRESETS["tiny"])
    opt = torch.optim.Adam(g.parameters(), lr=5e-3)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(opt, 1600)
    error = float(rmse(triplet.pose, triplet.gt)[0])
    assert error > 0.05  # copying the input is far off
    start = time.perf_counter()
    for step in range(1600):
        loss = ((run_model(g, triplet.pose, triplet.identity) - triplet.gt) ** 2).sum(-1).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        schedule.step()
        if step % 50 == 49:
            with torch.no_grad():
                error = float(rmse(run_model(g, triplet.pose, triplet.identity), triplet.gt)[0])
            if error < 0.002:
                break
    elapsed = time.perf_counter() - start
    print(f"overfit: {1000 * error:.2f} mm after {step + 1} steps in {elapsed:.1f} s")
    assert error < 0.002


def test_checkpoint_round_trip_gives_the_same_outputs(tiny_corpus, tmp_path):
    t = Trainer(_config(tiny_corpus, tmp_path))
    t.train_step()
    t.train_step()
    t.save()
    model = load_checkpoint(tmp_path / "last.pt")
    assert not model.training
    info = model.checkpoint
    assert (info.topology, info.n_vertices, info.step) == ("notoes_collapse5pc", 615, 2)
    assert len(info.sha256) == 64 and info.path == tmp_path / "last.pt"
    x = t.corpus.eval_triplets("val_unseen_identity")
    t.generator.eval()
    with torch.no_grad():
        torch.testing.assert_close(
            run_model(model, x.pose[:2], x.identity[:2], t.corpus.faces),
            run_model(t.generator, x.pose[:2], x.identity[:2], t.corpus.faces),
            rtol=0,
            atol=0,
        )
    data = read_checkpoint(tmp_path / "last.pt")
    assert TrainConfig.from_dict(data["train_config"]) == t.config
    assert data["corpus"]["digest"] == t.corpus.manifest["digest"]


def test_validate_handles_a_count_that_is_not_a_multiple_of_4(tiny_corpus, tmp_path):
    report = Trainer(_config(tiny_corpus, tmp_path, val_triplets=6)).validate()
    assert set(report) == set(SPLITS)
    for numbers in report.values():
        # the head starts at zero: the untrained model copies its input
        assert numbers["rmse_m"] == pytest.approx(numbers["copy_rmse_m"], rel=1e-5)


def _losses(out) -> list:
    records = [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]
    for r in records:
        r.pop("time_s", None)
    return records


def _assert_same_records(a: list, b: list) -> None:
    assert [r["step"] for r in a] == [r["step"] for r in b]
    for ra, rb in zip(a, b):
        assert ra.keys() == rb.keys()
        for key in ra:
            if key == "val":
                for split in ra["val"]:
                    for name, value in ra["val"][split].items():
                        assert math.isclose(value, rb["val"][split][name], rel_tol=1e-6)
            else:
                assert math.isclose(ra[key], rb[key], rel_tol=1e-6, abs_tol=1e-9), (ra["step"], key)


@pytest.mark.parametrize(
    "stop,saved",
    [(KeyboardInterrupt, 4), (RuntimeError, 3)],
    ids=["ctrl-c saves the finished steps", "a crash resumes from the last checkpoint"],
)
def test_resume_after_an_interruption_gives_the_same_losses(tiny_corpus, tmp_path, stop, saved):
    cfg = dict(steps=6, ckpt_every=3, identity_posed=0.5)
    straight = tmp_path / "straight"
    Trainer(_config(tiny_corpus, straight, **cfg)).fit(progress=False)

    broken = tmp_path / "broken"
    first = Trainer(_config(tiny_corpus, broken, **cfg))
    step = first.train_step

    def interrupted():
        if first.step == 4:  # four steps done, the last checkpoint at step 3
            raise stop
        return step()

    first.train_step = interrupted
    with pytest.raises(stop):
        first.fit(progress=False)
    assert read_checkpoint(broken / "last.pt")["step"] == saved
    Trainer(_config(tiny_corpus, broken, **cfg)).fit(resume=True, progress=False)

    a, b = _losses(straight), _losses(broken)
    assert [r["step"] for r in a] == [1, 2, 3, 4, 5, 6, 6]  # six steps, then validation
    _assert_same_records(a, b)
    for run in (straight, broken):  # one resumable state, no copies
        assert [p.name for p in run.glob("*.pt")] == ["last.pt"]
    sa, sb = read_checkpoint(straight / "last.pt"), read_checkpoint(broken / "last.pt")
    for part in ("generator", "discriminator"):
        for k, v in sa[part].items():
            torch.testing.assert_close(sb[part][k], v, rtol=1e-6, atol=1e-7)


def test_resume_of_a_finished_run_does_nothing(tiny_corpus, tmp_path):
    Trainer(_config(tiny_corpus, tmp_path, steps=2)).fit(progress=False)
    lines = (tmp_path / "log.jsonl").read_text()
    t = Trainer(_config(tiny_corpus, tmp_path, steps=2))
    t.fit(resume=True, progress=False)
    assert t.step == 2
    assert (tmp_path / "log.jsonl").read_text() == lines


@pytest.mark.slow
def test_two_process_ddp_run_on_gloo(tiny_corpus, tmp_path):
    out = tmp_path / "ddp"
    command = [
        sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2",
        "--master_port", str(29500 + os.getpid() % 1000),
        "-m", "sst_core.cli.train",
        "--corpus", str(tiny_corpus), "--out", str(out), "--preset", "tiny",
        "--steps", "4", "--batch", "2", "--max-vertices", "128", "--dist-vertices", "64",
        "--warmup", "1", "--val-every", "1000", "--val-triplets", "4",
        "--ckpt-every", "2", "--log-every", "1", "--threads", "1",
    ]  # fmt: skip
    env = dict(os.environ, OMP_NUM_THREADS="1")
    result = subprocess.run(command, capture_output=True, text=True, timeout=240, env=env)
    assert result.returncode == 0, result.stderr[-3000:]
    data = read_checkpoint(out / "last.pt")
    assert data["step"] == 4
    assert len(data["rng"]) == 2  # every rank's RNG state, for an exact resume
    assert data["rng"][0]["torch"].tolist() != data["rng"][1]["torch"].tolist()
    records = _losses(out)
    assert [r["step"] for r in records if "rec" in r] == [1, 2, 3, 4]  # rank 0 alone logs
    assert all(math.isfinite(r["total"]) for r in records if "total" in r)
    assert any("val" in r for r in records)


def test_gather_objects_returns_every_rank_and_keeps_its_tensors(tmp_path):
    store = torch.distributed.FileStore(str(tmp_path / "store"), 1)
    torch.distributed.init_process_group("gloo", store=store, rank=0, world_size=1)
    try:
        state = {"numpy": np.random.default_rng(3).bit_generator.state, "step": 2}
        gathered, kept = gather_objects(state, 1)
    finally:
        torch.distributed.destroy_process_group()
    assert gathered == [state]
    assert kept[0].numel() == len(pickle.dumps(state))  # the payload, held by the caller


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_training_on_cuda_with_bf16_autocast(tiny_corpus, tmp_path):
    t = Trainer(_config(tiny_corpus, tmp_path, device="cuda", steps=2, amp=True))
    t.fit(progress=False)
    assert all(p.device.type == "cuda" for p in t.generator.parameters())
    records = _losses(tmp_path)
    assert all(math.isfinite(r["total"]) for r in records if "total" in r)
    model = load_checkpoint(tmp_path / "last.pt")  # a CUDA run's checkpoint loads on the CPU
    assert next(model.parameters()).device.type == "cpu"


@pytest.mark.parametrize(
    "flags, message",
    [
        (["--val-every", "0"], "--val-every: must be at least 1, got 0"),
        (["--batch", "0"], "--batch: must be at least 1, got 0"),
        (["--lr", "0"], "--lr: must be positive, got 0.0"),
        (["--lr", "1e-4", "--lr-min", "1e-3"], "--lr-min: must lie in [0, --lr], got 0.001"),
        (["--random-share", "1.5"], "--random-share: is a share in [0, 1], got 1.5"),
        (["--w-edge", "-1"], "--w-edge: must not be negative, got -1.0"),
        (
            ["--context", "0.05", "0.02"],
            "--context: lengths must be positive, ascending; got (0.05, 0.02)",
        ),
        (
            ["--base-rotations", "learnt"],
            "--base-rotations: 'learnt' de-poses the pose by a de-poser: give --deposer",
        ),
    ],
)
def test_cli_refuses_values_no_run_can_use_before_writing(
    tiny_corpus, tmp_path, capsys, flags, message
):
    from sst_core.cli.train import main

    out = tmp_path / "run"
    quick = ["--steps", "1", "--batch", "2", "--max-vertices", "64", "--dist-vertices", "32",
             "--val-triplets", "2", "--threads", "1"]  # fmt: skip
    argv = ["--corpus", str(tiny_corpus), "--out", str(out), "--preset", "tiny", *quick, *flags]
    status = main(argv)  # the flags under test come last: argparse keeps the last value
    err = capsys.readouterr().err.strip()
    assert status == 2
    assert err == f"sst-train: error: {message}"
    assert not out.exists()


def test_trainer_checks_its_config(tiny_corpus, tmp_path):
    with pytest.raises(InputError, match="--log-every: must be at least 1, got 0"):
        Trainer(_config(tiny_corpus, tmp_path, log_every=0))
    assert not (tmp_path / "log.jsonl").exists()


def test_every_option_has_a_help_line_and_the_removed_ones_are_gone(capsys):
    from sst_core.cli.train import parser
    from sst_core.train_config import REMOVED

    p = parser()
    for action in p._actions:
        assert action.help and action.help.strip(), action.option_strings
    flags = {flag for action in p._actions for flag in action.option_strings}
    for name in REMOVED:
        assert "--" + name.replace("_", "-") not in flags, name


def test_a_config_of_an_earlier_run_reads_without_its_removed_options():
    shipped = {  # the sixteenth fine-tune's train_config, as its checkpoint stores it
        "corpus": "corpus", "method": "sst_residual", "identity_posed": 0.2, "depose": True,
        "deposer": "docs/training/state/deposer.pt", "identity_poses": 32,
        "pairs_per_pose": 2, "echo": 4, "mirror": 0.0, "depose_from": "identity",
        "keep_every": 300, "stop_at": 0, "context": [0.025, 0.05], "weights": {"edge": 0.5},
    }  # fmt: skip
    config = TrainConfig.from_dict(shipped)
    assert config.identity_posed == 0.2 and config.context == (0.025, 0.05)
    assert config.deposer == "docs/training/state/deposer.pt"
