"""Splits of ``report.json`` through the per-sequence path, beside the report's figures.

Each split's 48 stored triplets through :func:`sst_core.predict.predict` with
``sequences=True`` (each source body fitted once, as ``sst-eval`` now runs them), against
the figures ``docs/eval/report.json`` holds for the shipped model::

    OMP_NUM_THREADS=1 python bench/sequence_splits.py corpus docs/eval/report.json \\
        val_unseen_identity val_unseen_motion
"""

import sys
import time

import torch

from sst_core.corpus import Corpus
from sst_core.metrics import rmse, rmse_centred
from sst_core.predict import predict
from sst_core.transfer import load_pretrained


def main() -> None:
    import json

    torch.set_num_threads(1)
    corpus, report = Corpus(sys.argv[1]), json.load(open(sys.argv[2]))
    for split in sys.argv[3:]:
        t = corpus.eval_triplets(split)
        start = time.perf_counter()
        pred, _ = predict(load_pretrained(), t, 4, "cpu", corpus.faces, sequences=True)
        r, c = float(rmse(pred, t.gt).mean()) * 1e3, float(rmse_centred(pred, t.gt).mean()) * 1e3
        before = report["methods"]["shipped"][split]
        print(f"{split}: {r:.2f} mm ({c:.2f} centred), report {before['rmse_m'] * 1e3:.2f} "
              f"({before['rmse_centred_m'] * 1e3:.2f}); {len(set(t.source.tolist()))} bodies, "
              f"{time.perf_counter() - start:.0f} s", flush=True)


if __name__ == "__main__":
    main()
