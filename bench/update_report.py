"""Put one method's rows from new sst-eval reports into Table 1's report, keeping the others.

Table 1 (``docs/eval/report.json``) holds every method; re-evaluating all of them takes
hours here. When only the shipped model changes, evaluate it alone (on the same corpus,
several processes may share the splits) and merge its rows in: its splits, its inference
time, its checkpoint and the external checks replace the old ones; the other methods of the
new runs (ARAP, the copy floor) only add splits the table lacks. The report notes which run
measured what. The corpus digests must agree.

Run::

    sst-eval --corpus CORPUS --method shipped=sst_core/assets/sst_pretrained.pt --arap \
        --copy-floor --splits val_unseen_identity val_unseen_motion --out A
    sst-eval --corpus CORPUS --method shipped=sst_core/assets/sst_pretrained.pt \
        --splits val_random_pose ... --no-external --out B
    python bench/update_report.py docs/eval A/report.json B/report.json [--method shipped]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from sst_core.evaluate import Report, write_report


def merge(table: dict, runs: list, method: str, keep_time: bool = False) -> Report:
    """Table 1's report with ``method``'s rows (and the external checks) from ``runs``.

    ``keep_time``: keep the table's inference time of ``method`` (a run of a few splits,
    whose time per frame is not that of the whole table's).
    """
    digest = table["meta"]["corpus"]["digest"]
    methods = dict(table["methods"])
    rows = dict(methods.get(method, {}))
    ms, external, notes = dict(table["ms_per_frame"]), table.get("external"), []
    checkpoints = dict(table["meta"].get("checkpoints", {}))
    for path, run in runs:
        if run["meta"]["corpus"]["digest"] != digest:
            raise SystemExit(f"{path}: corpus {run['meta']['corpus']['digest']}, not {digest}")
        if method not in run["methods"]:
            raise SystemExit(f"{path}: no method {method!r}")
        rows.update(run["methods"][method])
        for other, by_split in run["methods"].items():  # splits the table lacks (the new ones)
            if other != method and other in methods:
                methods[other] = {**by_split, **methods[other]}
        if not keep_time:
            ms[method] = run["ms_per_frame"][method]
        checkpoints[method] = run["meta"]["checkpoints"][method]
        if run.get("external"):
            external = run["external"]
        notes.append(f"{method}: {', '.join(run['methods'][method])} from {path} "
                     f"({run['meta']['date']})")  # fmt: skip
    methods[method] = rows
    meta = dict(table["meta"], checkpoints=checkpoints)
    meta["merged"] = list(table["meta"].get("merged", [])) + notes
    return Report(methods=methods, ms_per_frame=ms, meta=meta, budget=table.get("budget"),
                  external=external)  # fmt: skip


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("table", type=Path, help="the folder of Table 1's report (docs/eval)")
    p.add_argument("runs", type=Path, nargs="+", help="report.json files of new sst-eval runs")
    p.add_argument("--method", default="shipped", help="the method whose rows are replaced")
    p.add_argument("--keep-time", action="store_true",
                   help="keep the table's time per frame of the method (a run of a few splits)")
    args = p.parse_args(argv)
    table = json.loads((args.table / "report.json").read_text())
    runs = [(str(r), json.loads(r.read_text())) for r in args.runs]
    report = merge(table, runs, args.method, args.keep_time)
    for path in write_report(report, args.table, force=True):
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
