"""Fixtures shared by the test modules (append new ones; keep each cheap or session-scoped)."""

import pytest


@pytest.fixture(scope="session")
def tiny_corpus(tmp_path_factory):
    """A 615-vertex corpus of 6 training identities and 8 evaluation triplets per split.

    Built once per session (about 20 s on 2 cores); read-only for the tests.
    """
    from sst_core.corpus import CorpusConfig, build_corpus

    out = tmp_path_factory.mktemp("tiny_corpus")
    config = CorpusConfig(topology="notoes_collapse5pc", n_train_identities=6, eval_triplets=8)
    build_corpus(out, config, progress=False)
    return out


@pytest.fixture(scope="session")
def tiny_checkpoint(tmp_path_factory):
    """A tiny generator with a non-zero head, saved as a 615-vertex checkpoint."""
    import torch
    from torch import nn

    from sst_core.checkpoint import save_checkpoint
    from sst_core.model import PRESETS, Generator

    torch.manual_seed(0)
    g = Generator(PRESETS["tiny"])
    nn.init.normal_(g.head.weight, std=0.2)
    nn.init.normal_(g.head.bias, std=0.05)
    path = tmp_path_factory.mktemp("ckpt") / "model.pt"
    payload = {
        "method": "sst",
        "model_config": PRESETS["tiny"].to_dict(),
        "train_config": {},
        "topology": "notoes_collapse5pc",
        "n_vertices": 615,
        "step": 7,
        "metrics": {"val_unseen_identity": {"rmse_m": 0.1}},
        "generator": g.state_dict(),
    }
    save_checkpoint(path, payload)
    return path


@pytest.fixture(scope="session")
def tiny_example(tmp_path_factory):
    """``sst-data export`` layout at 615 vertices: identity.ply, seq/ and gt/ (6 frames)."""
    from sst_core.demo import export_example

    out = tmp_path_factory.mktemp("example") / "walk"
    return export_example(out, "train_00", "walk", "val_tall", "notoes_collapse5pc", frames=6)


@pytest.fixture(autouse=True)
def _restore_threads():
    """The trainer sets torch's thread count process-wide; put it back after each test."""
    import torch

    threads = torch.get_num_threads()
    yield
    torch.set_num_threads(threads)
