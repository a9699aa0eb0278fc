import hashlib
import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from sst_core.body import get_body
from sst_core.corpus import SPLITS, Corpus, CorpusConfig, build_corpus, split_definition
from sst_core.identities import VALIDATION_IDENTITIES, training_identities
from sst_core.motions import get_motion

CONFIG = CorpusConfig(topology="notoes_collapse5pc", n_train_identities=6, eval_triplets=8)


def digests(folder):
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def test_same_seed_same_bytes(tiny_corpus, tmp_path):
    build_corpus(tmp_path / "again", CONFIG, progress=False)
    assert digests(tmp_path / "again") == digests(tiny_corpus)


def test_other_seed_other_identities():
    a = training_identities(6, seed=0)
    b = training_identities(6, seed=1)
    assert [i.phenotype for i in a] != [i.phenotype for i in b]
    assert [i.phenotype for i in a] == [i.phenotype for i in training_identities(6, seed=0)]


def test_manifest_and_splits(tiny_corpus):
    corpus = Corpus(tiny_corpus)
    manifest = json.loads((tiny_corpus / "manifest.json").read_text())
    assert set(manifest["splits"]) == set(SPLITS)
    splits = [i["split"] for i in manifest["identities"]]
    assert splits.count("train") == 6 and splits.count("val") >= 6 and splits.count("detail") >= 4
    assert sum(m["split"] == "train" for m in manifest["motions"]) == 21
    for name, digest in manifest["files"].items():
        assert hashlib.sha256((tiny_corpus / name).read_bytes()).hexdigest() == digest
    sources, targets, motions = corpus.members("val_unseen_both")
    assert set(corpus.identity_split[i] for i in targets) == {"val"}
    assert set(corpus.motions[m]["split"] for m in motions) == {"heldout"}


def test_ground_truth_equals_the_body_model(tiny_corpus):
    """A stored ground-truth frame is the body model's output for that identity and pose."""
    corpus = Corpus(tiny_corpus)
    body = get_body(CONFIG.topology)
    batch = corpus.eval_triplets("val_unseen_identity")
    for k in range(3):
        target = corpus.identities[batch.target[k]]
        motion = get_motion(corpus.motions[batch.motion[k]]["name"])
        t = batch.frame[k]
        expected = body.pose(
            body.rest_shape([target]),
            torch.tensor(motion.rotvecs[t : t + 1]),
            torch.tensor(motion.translation[t : t + 1]),
        )[0]
        torch.testing.assert_close(batch.gt[k], expected, atol=1e-5, rtol=0)
        source = corpus.identities[batch.source[k]]
        posed = body.pose(
            body.rest_shape([source]),
            torch.tensor(motion.rotvecs[t : t + 1]),
            torch.tensor(motion.translation[t : t + 1]),
        )[0]
        torch.testing.assert_close(batch.pose[k], posed, atol=1e-5, rtol=0)
        torch.testing.assert_close(
            batch.identity[k], body.neutral_vertices([target])[0], atol=1e-5, rtol=0
        )


def test_training_triplets(tiny_corpus):
    corpus = Corpus(tiny_corpus)
    batch = corpus.sample("train", 5, np.random.default_rng(3))
    assert batch.pose.shape == batch.gt.shape == batch.identity.shape == (5, 615, 3)
    assert (batch.source != batch.target).all()
    assert all(corpus.identity_split[i] == "train" for i in batch.target)
    again = corpus.sample("train", 5, np.random.default_rng(3))
    assert torch.equal(batch.gt, again.gt)
    framed = corpus.sample("train", 2, np.random.default_rng(4), identity_posed=1.0)
    neutral = corpus.neutral(framed.target)
    assert (framed.identity_motion >= 0).all()
    assert (framed.identity - neutral).norm(dim=-1).amax(dim=1).min() > 0.01
    plain = corpus.sample("train", 4, np.random.default_rng(4))
    assert (plain.identity_motion == -1).all()
    assert torch.equal(plain.identity, corpus.neutral(plain.target))


def test_random_share_picks_the_motion_kind(tiny_corpus):
    corpus = Corpus(tiny_corpus)
    split_of = [m["split"] for m in corpus.motions]
    only_random = corpus.sample("train", 6, np.random.default_rng(0), random_share=1.0)
    assert all(split_of[m] == "random" for m in only_random.motion)
    only_library = corpus.sample("train", 6, np.random.default_rng(0), random_share=0.0)
    assert all(split_of[m] == "train" for m in only_library.motion)


def test_new_validation_splits(tiny_corpus):
    corpus = Corpus(tiny_corpus)
    split_of = [m["split"] for m in corpus.motions]
    random = corpus.eval_triplets("val_random_pose")
    assert all(split_of[m] == "random_val" for m in random.motion)
    assert all(corpus.identity_split[i] == "val" for i in random.target)
    posed = corpus.eval_triplets("val_posed_identity")
    assert all(split_of[m] == "heldout" for m in posed.identity_motion)
    assert all(split_of[m] == "train" for m in posed.motion)
    # the identity mesh is the target in the held-out frame, exactly
    again = corpus.pose_frames(
        posed.target[:2], posed.identity_motion[:2], posed.identity_frame[:2]
    )
    torch.testing.assert_close(posed.identity[:2], again)


def test_eval_triplets_read_only_the_rows_asked_for(tiny_corpus):
    pose = np.load(tiny_corpus / "eval/train/pose.npy", mmap_mode="r")
    assert isinstance(pose, np.memmap) and pose.shape == (8, 615, 3)
    corpus = Corpus(tiny_corpus)
    first = corpus.eval_triplets("train", 3)
    every = corpus.eval_triplets("train")
    assert first.pose.shape == (3, 615, 3) and len(first.target) == 3
    assert every.pose.shape == (8, 615, 3)
    assert torch.equal(first.gt, every.gt[:3])


def test_resume_keeps_finished_parts(tmp_path, monkeypatch):
    """An interrupted build keeps what it finished and resumes with the same bytes."""
    import sst_core.corpus as corpus_module

    out = tmp_path / "c"
    real = corpus_module.Corpus.sample
    calls = {"n": 0}

    def failing(self, *args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt
        return real(self, *args, **kwargs)

    monkeypatch.setattr(corpus_module.Corpus, "sample", failing)
    with pytest.raises(KeyboardInterrupt):
        build_corpus(out, CONFIG, progress=False)
    state = json.loads((out / "build_state.json").read_text())
    assert "eval/train" in state["done"] and "eval/val_unseen_identity" not in state["done"]
    assert not (out / "manifest.json").exists()
    assert not list(out.rglob("*.tmp*"))
    before = (out / "eval/train/gt.npy").stat().st_mtime_ns
    monkeypatch.setattr(corpus_module.Corpus, "sample", real)
    build_corpus(out, CONFIG, progress=False)
    assert (out / "eval/train/gt.npy").stat().st_mtime_ns == before  # not redone


def test_resumed_build_equals_clean_build(tiny_corpus, tmp_path, monkeypatch):
    import sst_core.corpus as corpus_module

    out = tmp_path / "c"
    real = corpus_module.Corpus.sample

    def interrupt(self, split, *args, **kwargs):
        if split == "val_unseen_motion":
            raise KeyboardInterrupt
        return real(self, split, *args, **kwargs)

    monkeypatch.setattr(corpus_module.Corpus, "sample", interrupt)
    with pytest.raises(KeyboardInterrupt):
        build_corpus(out, CONFIG, progress=False)
    monkeypatch.setattr(corpus_module.Corpus, "sample", real)
    build_corpus(out, CONFIG, progress=False)
    ours = {k: v for k, v in digests(out).items() if k != "build_state.json"}
    clean = {k: v for k, v in digests(tiny_corpus).items() if k != "build_state.json"}
    assert ours == clean


def test_validation_identities_span_the_extremes():
    names = {i.name for i in VALIDATION_IDENTITIES}
    for word in ("heavy", "thin", "muscular", "short", "tall", "female", "male", "older", "teen"):
        assert f"val_{word}" in names
    body = get_body("notoes_collapse5pc")
    heights = body.neutral_vertices(list(VALIDATION_IDENTITIES))[..., 2].amax(dim=1)
    assert 1.2 < float(heights.min()) and float(heights.max()) < 2.2  # human, not babies or giants


def test_unknown_split():
    with pytest.raises(KeyError, match="valid"):
        split_definition("test")


def test_missing_corpus(tmp_path):
    with pytest.raises(FileNotFoundError, match="sst-data build"):
        Corpus(tmp_path)


def test_build_cli_progress_and_size(tmp_path):
    out = tmp_path / "cli_corpus"
    proc = subprocess.run(
        [sys.executable, "-m", "sst_core.cli.data", "build", "--out", str(out),
         "--topology", "notoes_collapse5pc", "--train-identities", "4", "--eval-triplets", "2"],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert "sst-data build" in proc.stderr  # the progress bar
    assert "MB in" in proc.stdout and (out / "manifest.json").exists()
