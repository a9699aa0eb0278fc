"""Corpus generation throughput at 12,272 vertices: batched posing versus one mesh at a time.

Run: ``python bench/bench_corpus.py [--batch 32] [--repeats 3]``. Both variants pose the same
identities at the same motion frames, interleaved in one process; the ratio is the number
that travels. Also times a whole default ``sst-data build`` when ``--build`` is given.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).parent))
from harness import Row, machine, measure_interleaved, table  # noqa: E402

from sst_core.body import get_body  # noqa: E402
from sst_core.corpus import CorpusConfig, all_identities, build_corpus  # noqa: E402
from sst_core.motions import get_motion  # noqa: E402


def main(argv=None) -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--batch", type=int, default=32)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--topology", default="notoes")
    p.add_argument("--build", action="store_true", help="also time a default sst-data build")
    args = p.parse_args(argv)
    body = get_body(args.topology)
    identities = [i for i, _ in all_identities(CorpusConfig())][: args.batch]
    rng = np.random.default_rng(0)
    walk = get_motion("walk")
    frames = rng.integers(walk.n_frames, size=len(identities))
    rot = torch.tensor(walk.rotvecs[frames])
    trans = torch.tensor(walk.translation[frames])
    rest = body.rest_shape(identities)
    singles = [body.rest_shape([i]) for i in identities]

    def batched():
        return body.pose(rest, rot, trans)

    def one_at_a_time():
        return [body.pose(s, rot[k : k + 1], trans[k : k + 1]) for k, s in enumerate(singles)]

    assert torch.allclose(torch.cat(one_at_a_time()), batched(), atol=1e-5)
    times = measure_interleaved(
        {"batched": batched, "one at a time": one_at_a_time}, repeats=args.repeats
    )
    rows = [Row(name, t, len(identities)) for name, t in times.items()]
    print(f"# corpus generation, {body.n_vertices:,} vertices, batch {len(identities)}")
    print(f"# {machine()}")
    print(table(rows, "one at a time", unit="meshes"))
    if args.build:
        out = Path(tempfile.mkdtemp(prefix="sst_corpus_bench_"))
        start = time.perf_counter()
        build_corpus(out / "corpus", CorpusConfig(), progress=False)
        elapsed = time.perf_counter() - start
        size = sum(f.stat().st_size for f in (out / "corpus").rglob("*") if f.is_file())
        print(f"default sst-data build: {elapsed:.1f} s, {size / 1e6:.1f} MB on disk")
        shutil.rmtree(out)


if __name__ == "__main__":
    main()
