"""The two held-out synthetic splits: a meshing of anny and builds training never saw.

Both are the corpus's :data:`FOREIGN_FROM` triplets (unseen identities x unseen motions)
changed so that the ground truth stays exact, evaluated as ordinary splits by
:func:`sst_core.evaluate.evaluate` (``--external``) and summarised with their ratio to
:data:`RATIO_SPLIT` in ``report.json["external"]``:

- **val_foreign_template** (:func:`foreign_triplets`): resampled onto the meshing reserved
  for evaluation (:data:`sst_core.meshing.EVAL_MESHING`), the ground truth through
  barycentric coordinates: the path a template that is not anny's takes;
- **val_extreme_build** (:func:`build_triplets`): each identity (and its ground truth) given
  one of the held-out builds past anny's phenotype space (:func:`sst_core.builds.eval_builds`,
  a seed training never draws from) before skinning.
"""

from __future__ import annotations

import numpy as np
import torch

FOREIGN_SPLIT = "val_foreign_template"
FOREIGN_FROM = "val_unseen_both"  # the corpus split resampled onto the held-out meshing
BUILD_SPLIT = "val_extreme_build"  # the same triplets, each identity given a held-out build
RATIO_SPLIT = "val_unseen_identity"


def foreign_triplets(corpus, meshing=None):
    """:data:`FOREIGN_FROM`'s evaluation triplets resampled onto the held-out meshing.

    Parameters
    ----------
    corpus : sst_core.corpus.Corpus
    meshing : sst_core.meshing.Meshing, optional
        Default :func:`sst_core.meshing.eval_meshing` of the corpus's topology (reserved:
        never trained on).

    Returns
    -------
    tuple
        ``(Triplets on the new meshing, the meshing)``.
    """
    import dataclasses

    from sst_core.meshing import eval_meshing, resample

    meshing = meshing if meshing is not None else eval_meshing(corpus.config.topology)
    triplets = corpus.eval_triplets(FOREIGN_FROM)

    def move(x):
        return torch.from_numpy(resample(x, corpus.faces, meshing.face_index, meshing.weights))

    moved = {k: move(getattr(triplets, k)) for k in ("pose", "identity", "gt")}
    return dataclasses.replace(triplets, **moved), meshing


def build_triplets(corpus):
    """:data:`FOREIGN_FROM`'s evaluation triplets, each identity given a held-out build.

    The identity mesh (neutral, or posed where the split poses it) and the ground truth
    are posed again from the identity's rest shape plus its build
    (:func:`sst_core.builds.eval_builds`, one per triplet); the source is unchanged.
    """
    import dataclasses

    from sst_core.builds import eval_builds

    triplets = corpus.eval_triplets(FOREIGN_FROM)
    builds = eval_builds(len(triplets.target))
    gt = corpus.pose_frames(triplets.target, triplets.motion, triplets.frame, builds)
    identity = corpus.neutral(triplets.target, builds)
    posed = np.flatnonzero(triplets.identity_motion >= 0)
    if len(posed):
        identity[posed] = corpus.pose_frames(
            triplets.target[posed], triplets.identity_motion[posed],
            triplets.identity_frame[posed], [builds[b] for b in posed],
        )  # fmt: skip
    return dataclasses.replace(triplets, identity=identity, gt=gt, target_builds=tuple(builds))


def split_rows(methods: dict, split: str) -> dict:
    """``{method: {"rmse_m", "rmse_centred_m", "ratio_to_val_unseen_identity"}}`` of a split."""
    rows = {}
    for name, by_split in methods.items():
        if split not in by_split:
            continue
        m = by_split[split]
        row = {"rmse_m": m["rmse_m"], "rmse_centred_m": m["rmse_centred_m"]}
        if RATIO_SPLIT in by_split:
            row[f"ratio_to_{RATIO_SPLIT}"] = m["rmse_m"] / by_split[RATIO_SPLIT]["rmse_m"]
        rows[name] = row
    return rows


def build_summary(methods: dict) -> dict:
    """``val_extreme_build`` per method with its ratio to ``val_unseen_identity``."""
    return {"from_split": FOREIGN_FROM, "methods": split_rows(methods, BUILD_SPLIT)}


def foreign_summary(methods: dict, meshing) -> dict:
    """``val_foreign_template`` per method with its ratio to ``val_unseen_identity``.

    Parameters
    ----------
    methods : dict
        :attr:`sst_core.evaluate.Report.methods`.
    meshing : sst_core.meshing.Meshing
        The meshing it was measured on, recorded.
    """
    import dataclasses

    spec = {**dataclasses.asdict(meshing.spec), "n_vertices": meshing.n_vertices,
            "n_faces": len(meshing.faces)}  # fmt: skip
    return {"from_split": FOREIGN_FROM, "meshing": spec,
            "methods": split_rows(methods, FOREIGN_SPLIT)}  # fmt: skip


def split_table(rows: dict) -> list:
    """The markdown table of :func:`split_rows`, millimetres."""
    body = []
    for name, m in rows.items():
        ratio = m.get(f"ratio_to_{RATIO_SPLIT}")
        body.append([name, f"{1000 * m['rmse_m']:.1f}", f"{1000 * m['rmse_centred_m']:.1f}",
                     f"{ratio:.2f}" if ratio is not None else "-"])  # fmt: skip
    return markdown_table(["method", "RMSE", "centred RMSE", f"/ {RATIO_SPLIT}"], body)


def markdown_table(header: list, rows: list) -> list:
    """Markdown table lines: a header row, its rule, a row per list of cells."""
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header),
            *("| " + " | ".join(r) + " |" for r in rows)]  # fmt: skip
