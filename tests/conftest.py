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
