"""Checks on meshes nobody on this project made (``../shared/external/``).

Two measures, each for every method evaluated and for the two baselines (the ARAP fit,
:class:`sst_core.arap.ArapMethod`, and copying the source), ``report.json["external"]``:

- **TOSCA self-transfer** (:data:`TOSCA_PAIRS`): identity = pose *p* of a person, source =
  pose *q* of the same person, so the exact answer is the source. Centred RMSE (output and
  source each on its own centroid, :func:`sst_core.metrics.rmse_centred`), in metres:
  the distortion a transfer adds. Copying the source is 0 by construction.
- **SMPL demo, different people** (:data:`SMPL_PAIRS`; no ground truth): the output's
  enclosed volume against the identity's in % (:func:`volume_error_pct`: did the build
  come across?) and the mean angle between corresponding vertex normals of output and
  source in degrees (:func:`normal_angle_deg`: did the pose?).
Beside them ``report.json["external"]`` holds the two held-out synthetic splits,
``val_foreign_template`` and ``val_extreme_build`` (:mod:`sst_core.heldout`).

The files' up axis is decided once per file from all its meshes
(:func:`sst_core.upaxis.decide_up`), or given. Every measure here is unchanged by a
rotation shared by output and reference, so nothing is rotated back.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
import torch

from sst_core.arap import ArapMethod
from sst_core.baselines import CopyInput
from sst_core.geometry import vertex_normals
from sst_core.heldout import BUILD_SPLIT, FOREIGN_SPLIT, markdown_table, split_table
from sst_core.metrics import rmse_centred
from sst_core.upaxis import decide_up

ENV_ROOT = "SST_EXTERNAL"
ARAP, COPY = "arap", "copy_input"

# (identity pose, source pose) per person, by the files' pose numbers: a standing identity
# onto a moved pose, a crouching, kneeling or lying one among them, and one the other way
# round. Nine transfers of 45-52k vertices: a few minutes on a CPU.
TOSCA_PAIRS = {
    "david": ((0, 1), (0, 11), (10, 0)),
    "michael": ((0, 2), (0, 11), (5, 0)),
    "victoria": ((0, 2), (0, 7), (12, 0)),
}
# The five people of the SMPL demo, one mesh each (person 13 has two meshes, NPT's is
# used; 14 is only in NPT's folder, 18, 26 and 29 only in the copy):
SMPL_PEOPLE = {
    "13": "jiashunwang/13_643.obj",
    "14": "jiashunwang/14_664.obj",
    "18": "KangsanKim07/18_0.obj",
    "26": "KangsanKim07/26_1.obj",
    "29": "KangsanKim07/29_795.obj",
}
# (identity, source): four pairs of people each way, spanning the volumes (39 L for 26 to
# 166 L for 18), the heaviest onto the thinnest among them.
SMPL_PAIRS = (
    ("18", "26"), ("26", "18"), ("13", "29"), ("29", "13"),
    ("14", "18"), ("18", "14"), ("26", "29"), ("29", "26"),
)  # fmt: skip


# -- the measures ----------------------------------------------------------------------------


def enclosed_volume(vertices, faces) -> np.ndarray:
    """Signed enclosed volume of closed meshes (divergence theorem), cubic metres.

    Positive for outward-facing (counter-clockwise) triangles; the same as
    ``trimesh.Trimesh(vertices, faces).volume`` for a watertight mesh.

    Parameters
    ----------
    vertices : array_like
        ``(V, 3)`` or ``(B, V, 3)``.
    faces : array_like
        ``(F, 3)``.

    Returns
    -------
    float or np.ndarray
        ``()`` or ``(B,)``.
    """
    v = np.asarray(vertices, dtype=np.float64)
    tri = v[..., np.asarray(faces), :]  # (..., F, 3, 3)
    det = np.einsum("...i,...i->...", tri[..., 0, :], np.cross(tri[..., 1, :], tri[..., 2, :]))
    return det.sum(axis=-1) / 6.0  # (...,)


def volume_error_pct(output, identity, faces) -> np.ndarray:
    """Signed error of the output's enclosed volume against the identity's, in %.

    ``100 * (V(output) - V(identity)) / V(identity)``; negative: the output lost volume.

    Parameters
    ----------
    output, identity : array_like
        ``(V, 3)`` or ``(B, V, 3)`` closed meshes of one template.
    faces : array_like
        ``(F, 3)``.

    Returns
    -------
    float or np.ndarray
        ``()`` or ``(B,)``.
    """
    ref = enclosed_volume(identity, faces)
    return 100.0 * (enclosed_volume(output, faces) - ref) / ref


def normal_angle_deg(output, source, faces) -> np.ndarray:
    """Mean angle between corresponding unit vertex normals of two meshes, in degrees.

    Normals are area-weighted (:func:`sst_core.geometry.vertex_normals`).

    Parameters
    ----------
    output, source : array_like
        ``(V, 3)`` or ``(B, V, 3)`` of one template.
    faces : array_like
        ``(F, 3)``.

    Returns
    -------
    float or np.ndarray
        ``()`` or ``(B,)``.
    """
    a = torch.as_tensor(np.asarray(output, dtype=np.float64))
    b = torch.as_tensor(np.asarray(source, dtype=np.float64))
    single = a.ndim == 2
    a, b = (a[None], b[None]) if single else (a, b)
    f = torch.as_tensor(np.asarray(faces, dtype=np.int64))
    cos = (vertex_normals(a, f) * vertex_normals(b, f)).sum(-1).clamp(-1.0, 1.0)  # (B, V)
    angle = torch.rad2deg(torch.arccos(cos)).mean(-1).numpy()  # (B,)
    return angle[0] if single else angle


# -- methods on meshes of any template -------------------------------------------------------


def for_faces(method, faces):
    """The method to run on meshes with triangles ``faces``: an ARAP fit needs their own."""
    if isinstance(method, ArapMethod) and not np.array_equal(method.faces, faces):
        return ArapMethod(faces, **method.options)
    return method


def transfer_with(
    method, identity: np.ndarray, frames: np.ndarray, faces, register: bool = False
) -> np.ndarray:
    """Run any evaluated method on one identity ``(V, 3)`` and its frames ``(T, V, 3)``.

    A network goes through :func:`sst_core.transfer.transfer` (``register``: its canonical
    frames weighted by a registration of anny to the template, as ``sst-transfer`` does);
    copying returns the frames; the ARAP fit is made for ``faces``.
    """
    from sst_core.transfer import transfer

    if isinstance(method, CopyInput):
        return np.array(frames, dtype=np.float32)
    if isinstance(method, torch.nn.Module):
        return transfer(method, identity, frames, faces=faces, register=register)
    method = for_faces(method, np.asarray(faces, np.int64))
    pose = torch.as_tensor(np.asarray(frames, np.float32))  # (T, V, 3)
    ident = torch.as_tensor(np.asarray(identity, np.float32)).expand_as(pose).contiguous()
    return method(pose, ident).numpy()


# -- the files -------------------------------------------------------------------------------


def default_root() -> Path:
    """``$SST_EXTERNAL``, else ``shared/external`` beside the repository (``../shared``)."""
    if os.environ.get(ENV_ROOT):
        return Path(os.environ[ENV_ROOT])
    return Path(__file__).resolve().parents[2] / "shared" / "external"


def missing(root) -> str | None:
    """Why the external checks cannot run on ``root`` (one line), ``None`` when they can."""
    root = Path(root)
    if not root.is_dir():
        return f"no external meshes at {root}"
    names = ["smpl_demo.npz"] + [f"tosca_{p}.npz" for p in TOSCA_PAIRS]
    absent = [n for n in names if not (root / n).is_file()]
    if len(absent) == len(names):
        return f"no external meshes at {root} (none of {', '.join(names)})"
    return None


def load_npz(path, up: str | None = None) -> tuple:
    """One external file, converted to Z up: ``(vertices (N, V, 3), faces, labels, UpAxis)``.

    The up axis is ``up``, else decided once from all the file's meshes.
    """
    data = np.load(path)
    vertices = data["vertices"].astype(np.float32)  # (N, V, 3)
    label = next(k for k in data.files if k not in ("vertices", "faces"))
    axis = decide_up(vertices[0], vertices[1:], given=up, path=path)
    return axis.to_z_up(vertices), data["faces"].astype(np.int64), list(data[label]), axis


def _timed(method, identity, frames, faces, clock: dict, name: str, register=False):
    start = time.perf_counter()
    out = transfer_with(method, identity, frames, faces, register)
    spent, count = clock.get(name, (0.0, 0))
    clock[name] = (spent + time.perf_counter() - start, count + len(frames))
    return out


def tosca_self_transfer(
    methods: dict, root, up: str | None = None, progress=None, register: bool = False
) -> dict:
    """Centred RMSE of each method over :data:`TOSCA_PAIRS`; the exact answer is the source.

    Parameters
    ----------
    methods : dict
        ``{name: method}`` (a network, :class:`~sst_core.baselines.CopyInput`, an
        :class:`~sst_core.arap.ArapMethod`).
    root : path-like
        The folder of ``tosca_<person>.npz``; a person whose file is absent is skipped.
    up : str, optional
        ``"y"`` or ``"z"`` for every file; ``None``: decided per file from all its meshes.
    progress : callable, optional
        Called with a short label before each method runs on a person.
    register : bool
        Networks read each template's canonical frames with the weights of a
        registration of anny to it (:func:`transfer_with`); the first identity of a
        template registers it.

    Returns
    -------
    dict
        ``{"pairs": {person: [[p, q], ...]}, "up": {person: axis}, "methods": {name:
        {"rmse_centred_m", "worst_rmse_centred_m", "worst_pair", "per_person",
        "per_pair"}}, "seconds_per_frame": {name: s}}``.
    """
    root = Path(root)
    per_pair = {name: {} for name in methods}
    result = {"pairs": {}, "up": {}, "n_vertices": {}}
    clock: dict = {}
    for person, pairs in TOSCA_PAIRS.items():
        path = root / f"tosca_{person}.npz"
        if not path.is_file():
            continue
        vertices, faces, poses, axis = load_npz(path, up)
        index = {int(p): i for i, p in enumerate(poses)}
        result["pairs"][person] = [list(p) for p in pairs]
        result["up"][person], result["n_vertices"][person] = axis.axis, int(vertices.shape[1])
        if axis.note(path.name):
            result.setdefault("notes", []).append(axis.note(path.name))
        by_identity: dict = {}
        for p, q in pairs:
            by_identity.setdefault(p, []).append(q)
        for name, method in methods.items():
            if progress:
                progress(f"tosca {person} {name}")
            for p, sources in by_identity.items():
                frames = vertices[[index[q] for q in sources]]  # (k, V, 3)
                out = _timed(method, vertices[index[p]], frames, faces, clock, name, register)
                for q, err in zip(sources, np.atleast_1d(rmse_centred(out, frames))):
                    per_pair[name][f"{person} {p}>{q}"] = float(err)
    result["methods"] = {}
    for name, errors in per_pair.items():
        if not errors:
            continue
        worst = max(errors, key=errors.get)
        people = {k.split()[0] for k in errors}
        result["methods"][name] = {
            "rmse_centred_m": float(np.mean(list(errors.values()))),
            "worst_rmse_centred_m": errors[worst],
            "worst_pair": worst,
            "per_person": {
                p: float(np.mean([e for k, e in errors.items() if k.split()[0] == p]))
                for p in sorted(people)
            },
            "per_pair": errors,
        }
    result["seconds_per_frame"] = {n: s / max(c, 1) for n, (s, c) in clock.items()}
    return result


def smpl_demo(
    methods: dict, root, up: str | None = None, progress=None, register: bool = False
) -> dict:
    """Volume error against the identity and normal angle to the source over :data:`SMPL_PAIRS`.

    Parameters
    ----------
    methods, root, up, progress, register
        As for :func:`tosca_self_transfer`; the file is ``smpl_demo.npz``.

    Returns
    -------
    dict
        ``{"pairs", "up", "volumes_l": {person: litres}, "methods": {name:
        {"volume_error_pct_mean" (of the absolute errors), "volume_error_pct_worst"
        (signed, largest in size), "worst_pair", "normal_angle_deg" (mean over pairs),
        "per_pair": {"18>26": {"volume_error_pct", "normal_angle_deg"}}}},
        "seconds_per_frame"}``; ``{}`` when the file is absent.
    """
    path = Path(root) / "smpl_demo.npz"
    if not path.is_file():
        return {}
    vertices, faces, names, axis = load_npz(path, up)
    mesh = {person: vertices[names.index(name)] for person, name in SMPL_PEOPLE.items()}
    volumes = enclosed_volume(np.stack(list(mesh.values())), faces)
    result = {
        "pairs": [list(p) for p in SMPL_PAIRS],
        "people": dict(SMPL_PEOPLE),
        "up": axis.axis,
        "notes": [axis.note(path.name)] if axis.note(path.name) else [],
        "volumes_l": {p: round(float(v) * 1000.0, 2) for p, v in zip(mesh, volumes)},
        "methods": {},
    }
    clock: dict = {}
    for name, method in methods.items():
        if progress:
            progress(f"smpl_demo {name}")
        rows = {}
        for i, j in SMPL_PAIRS:
            out = _timed(method, mesh[i], mesh[j][None], faces, clock, name, register)[0]
            rows[f"{i}>{j}"] = {
                "volume_error_pct": float(volume_error_pct(out, mesh[i], faces)),
                "normal_angle_deg": float(normal_angle_deg(out, mesh[j], faces)),
            }
        worst = max(rows, key=lambda k: abs(rows[k]["volume_error_pct"]))
        result["methods"][name] = {
            "volume_error_pct_mean": float(np.mean([abs(r["volume_error_pct"])
                                                    for r in rows.values()])),
            "volume_error_pct_worst": rows[worst]["volume_error_pct"],
            "worst_pair": worst,
            "normal_angle_deg": float(np.mean([r["normal_angle_deg"] for r in rows.values()])),
            "per_pair": rows,
        }  # fmt: skip
    result["seconds_per_frame"] = {n: s / max(c, 1) for n, (s, c) in clock.items()}
    return result


def notes(external: dict) -> list:
    """The one-line notes on files whose Y up was decided automatically."""
    return [n for key in ("tosca", "smpl_demo") for n in external.get(key, {}).get("notes", [])]


def run_external(
    methods: dict, root=None, up: str | None = None, progress=None, register: bool = False
) -> dict:
    """TOSCA self-transfer and the SMPL demo for ``methods`` plus ARAP and copying the source.

    Parameters
    ----------
    methods : dict
        ``{name: method}``; :data:`ARAP` and :data:`COPY` are added where absent.
    root : path-like, optional
        The folder of the external files (default :func:`default_root`).
    up, progress, register
        As for :func:`tosca_self_transfer`.

    Returns
    -------
    dict
        ``{"root", "tosca", "smpl_demo"}``, or ``{"root", "skipped": reason}`` when the
        folder or its files are absent.
    """
    root = Path(root) if root is not None else default_root()
    reason = missing(root)
    if reason:
        return {"root": str(root), "skipped": reason}
    methods = dict(methods)
    methods.setdefault(ARAP, ArapMethod(np.empty((0, 3), np.int64)))  # for_faces: per file
    methods.setdefault(COPY, CopyInput())
    return {
        "root": str(root),
        "tosca": tosca_self_transfer(methods, root, up, progress, register),
        "smpl_demo": smpl_demo(methods, root, up, progress, register),
    }


def render_markdown(external: dict) -> str:
    """The report's section on the external checks, millimetres, % and degrees."""
    lines = ["", "## External checks"]
    if external.get("skipped"):
        lines += ["", f"TOSCA and SMPL demo skipped: {external['skipped']}."]
    tosca = external.get("tosca", {})
    if tosca.get("methods"):
        people = list(tosca["pairs"])
        pairs = "; ".join(f"{p} {', '.join(f'{a}>{b}' for a, b in v)}"
                          for p, v in tosca["pairs"].items())  # fmt: skip
        lines += ["", f"TOSCA self-transfer (identity pose > source pose: {pairs}); the exact "
                  "answer is the source. Centred RMSE, mm.", ""]  # fmt: skip
        lines += markdown_table(["method", "mean", "worst (pair)", *people], [
            [name, f"{1000 * m['rmse_centred_m']:.1f}",
             f"{1000 * m['worst_rmse_centred_m']:.1f} ({m['worst_pair']})",
             *(f"{1000 * m['per_person'][p]:.1f}" for p in people)]
            for name, m in tosca["methods"].items()
        ])  # fmt: skip
    smpl = external.get("smpl_demo", {})
    if smpl.get("methods"):
        pairs = ", ".join(f"{a}>{b}" for a, b in smpl["pairs"])
        lines += ["", f"SMPL demo, identity > source ({pairs}): enclosed volume against the "
                  "identity's (mean of |error|, and the worst pair, signed) and mean angle "
                  "of the vertex normals to the source's.", ""]  # fmt: skip
        lines += markdown_table(["method", "volume error", "worst (pair)", "normal angle"], [
            [name, f"{m['volume_error_pct_mean']:.1f} %",
             f"{m['volume_error_pct_worst']:+.1f} % ({m['worst_pair']})",
             f"{m['normal_angle_deg']:.1f}°"]
            for name, m in smpl["methods"].items()
        ])  # fmt: skip
    foreign = external.get(FOREIGN_SPLIT, {})
    if foreign.get("methods"):
        spec = foreign["meshing"]
        lines += ["", f"{FOREIGN_SPLIT}: {foreign['from_split']} resampled onto the held-out "
                  f"meshing (seed {spec['seed']}, {spec['n_vertices']:,} vertices), mm.",
                  ""]  # fmt: skip
        lines += split_table(foreign["methods"])
    builds = external.get(BUILD_SPLIT, {})
    if builds.get("methods"):
        lines += ["", f"{BUILD_SPLIT}: {builds['from_split']} with each identity given a "
                  "held-out build past anny's (sst_core.builds.eval_builds), mm.", ""]  # fmt: skip
        lines += split_table(builds["methods"])
    return "\n".join(lines) + "\n"
