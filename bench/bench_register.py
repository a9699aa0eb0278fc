"""anny registered to foreign templates (:mod:`sst_core.register`), on ``shared/external/``.

For each template, anny is registered to one standing mesh (SMPL demo mesh 0, TOSCA pose
0): the time, and the surface distances both ways (mean / max, mm: registered anny's
vertices to the foreign surface, the foreign vertices to registered anny's surface).
Then other meshes of the template go through anny and back (``from_anny(to_anny(x))``):
the round-trip error, mean / max per vertex, mm. With ``--posed``, anny is registered to
a posed mesh of SMPL and of TOSCA michael as well, and each anny vertex's point on the
standing mesh is compared between that map and the standing one. With ``--transfer``,
the shipped model runs on a few pairs directly on the foreign template and through the
map in anny's topology: TOSCA self-transfer (identity pose 0, source pose q: the answer
is q) centred RMSE, and the SMPL demo's cross-identity volume error of the output against
the identity's. ``--synthetic`` alone registers to anny bodies given on anny's 1,229-vertex
meshing, standing and posed, where the true 12,272-vertex mesh is known::

    python bench/bench_register.py [--posed] [--transfer] [--external ../shared/external]
    python bench/bench_register.py --synthetic  # anny on its 1,229-vertex meshing
"""

from __future__ import annotations

import argparse
import os
import pathlib
import tempfile
import time

import numpy as np

from sst_core.io import y_up_to_z_up
from sst_core.metrics import rmse_centred
from sst_core.register import template_map

TEMPLATES = {  # file: (registration mesh, meshes for the round trip)
    "smpl_demo": (0, (1, 2, 3, 5)),
    "tosca_david": (0, (1, 2, 5)),
    "tosca_michael": (0, (2, 5, 11)),
    "tosca_victoria": (0, (1, 4, 6)),
}
POSED = (("smpl_demo", 2), ("tosca_michael", 3))  # registration meshes in a pose of their own
TOSCA_PAIRS = (("tosca_david", 0, 1), ("tosca_michael", 0, 3))  # identity, source poses
SMPL_PAIRS = ((0, 2), (2, 0))  # identity, source meshes


def load(folder: pathlib.Path, name: str) -> tuple:
    data = np.load(folder / f"{name}.npz")
    vertices = data["vertices"].astype(np.float64)
    if name.startswith("smpl"):
        vertices = y_up_to_z_up(vertices)
    return vertices, data["faces"].astype(np.int64)


def volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Enclosed volume of a closed mesh, m^3 (divergence theorem)."""
    tri = vertices[faces]
    return float(np.einsum("fi,fi->f", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6)


def synthetic() -> None:
    """anny on its 1,229-vertex meshing, standing and posed: the true notoes mesh is known."""
    import torch

    from sst_core.body import Identity, get_body
    from sst_core.register import register_template
    from sst_core.surface import project_to_surface

    ident = Identity("bench", {"gender": 0.2, "weight": 0.7, "height": 0.6, "muscle": 0.4})
    coarse, fine = get_body("notoes_collapse10pc"), get_body("notoes")
    pose = torch.zeros(1, fine.n_bones, 3)
    for bone, rotvec in {
        "upperarm01.L": (0, 0.6, 0),
        "upperarm01.R": (0, -0.3, 0),
        "upperleg01.L": (-0.5, 0, 0),
        "lowerleg01.L": (0.6, 0, 0),
        "spine03": (0, 0, 0.3),
    }.items():
        pose[0, fine.bone_labels.index(bone)] = torch.tensor(rotvec)
    print(
        "\n| anny on notoes_collapse10pc | registration s | resampled vs true notoes, "
        "per vertex mean/median/p95 mm | off the true surface mean mm |"
    )
    print("|---|---|---|---|")
    for name, rotvecs in (("standing", torch.zeros_like(pose)), ("posed", pose)):
        move = torch.zeros(1, 3)
        given = coarse.pose(coarse.rest_shape([ident]), rotvecs, move)[0].numpy()
        truth = fine.pose(fine.rest_shape([ident]), rotvecs, move)[0].numpy()
        mapping = register_template(given, coarse.faces)
        resampled = mapping.to_anny(given, coarse.faces)
        error = 1e3 * np.linalg.norm(resampled - truth, axis=1)
        off = 1e3 * project_to_surface(resampled, truth, fine.faces).distance.mean()
        print(
            f"| {name} | {mapping.stats['seconds']:.0f} | {error.mean():.1f} / "
            f"{np.median(error):.1f} / {np.percentile(error, 95):.1f} | {off:.2f} |",
            flush=True,
        )


def registration(folder: pathlib.Path) -> dict:
    maps = {}
    print(
        "| template | V | registration s | anny->foreign mean/max mm | foreign->anny mean/max mm "
        "| round trip meshes | round trip mean/max mm |"
    )
    print("|---|---|---|---|---|---|---|")
    for name, (first, others) in TEMPLATES.items():
        vertices, faces = load(folder, name)
        start = time.perf_counter()
        mapping = template_map(vertices[first], faces)
        seconds = mapping.stats.get("seconds", time.perf_counter() - start)
        maps[name] = (mapping, vertices, faces)
        errors = []
        for i in others:
            back = mapping.from_anny(mapping.to_anny(vertices[i], faces))
            errors.append(np.linalg.norm(back - vertices[i], axis=1))  # (V,)
        errors = 1e3 * np.concatenate(errors)
        s = mapping.stats
        print(
            f"| {name} | {len(vertices[0]):,} | {seconds:.0f} | "
            f"{s['anny_to_foreign_mean_mm']:.2f} / {s['anny_to_foreign_max_mm']:.1f} | "
            f"{s['foreign_to_anny_mean_mm']:.2f} / {s['foreign_to_anny_max_mm']:.1f} | "
            f"{', '.join(map(str, others))} | {errors.mean():.2f} / {errors.max():.1f} |",
            flush=True,
        )
    return maps


def posed(maps: dict) -> None:
    """Registered to a posed mesh instead: its distances, and how far its correspondence is
    from the standing registration's (each anny vertex's point on the standing mesh)."""
    from sst_core.errors import InputError
    from sst_core.register import register_template

    print(
        "\n| template, posed mesh | registration s | anny->foreign mean/max mm "
        "| foreign->anny mean/max mm | anny vertex vs standing map mean/median/p95 mm |"
    )
    print("|---|---|---|---|---|")
    for name, i in POSED:
        standing, vertices, faces = maps[name]
        try:
            mapping = register_template(vertices[i], faces)
        except InputError as e:
            print(f"| {name} {i} | refused: {e} | | | |", flush=True)
            continue
        first = TEMPLATES[name][0]
        gap = 1e3 * np.linalg.norm(
            mapping.to_anny(vertices[first], faces) - standing.to_anny(vertices[first], faces),
            axis=1,
        )
        s = mapping.stats
        print(
            f"| {name} {i} | {s['seconds']:.0f} | "
            f"{s['anny_to_foreign_mean_mm']:.2f} / {s['anny_to_foreign_max_mm']:.1f} | "
            f"{s['foreign_to_anny_mean_mm']:.2f} / {s['foreign_to_anny_max_mm']:.1f} | "
            f"{gap.mean():.1f} / {np.median(gap):.1f} / {np.percentile(gap, 95):.1f} |",
            flush=True,
        )


def through(model, mapping, identity, source, faces):
    """The model in anny's topology: both meshes resampled, the output mapped back."""
    from sst_core.transfer import transfer

    ia, sa = mapping.to_anny(identity, faces), mapping.to_anny(source, faces)
    return mapping.from_anny(transfer(model, ia, sa[None], faces=mapping.anny_faces)[0])


def transfers(maps: dict) -> None:
    from sst_core.transfer import load_pretrained, transfer

    model = load_pretrained()
    print("\n| pair | measure | direct on the template | through anny (map) | s direct / map |")
    print("|---|---|---|---|---|")
    for name, p, q in TOSCA_PAIRS:
        mapping, vertices, faces = maps[name]
        t0 = time.perf_counter()
        direct = transfer(model, vertices[p], vertices[q][None], faces=faces)[0]
        t1 = time.perf_counter()
        mapped = through(model, mapping, vertices[p], vertices[q], faces)
        t2 = time.perf_counter()
        e_direct = 1e3 * rmse_centred(direct, vertices[q])
        e_map = 1e3 * rmse_centred(mapped, vertices[q])
        print(
            f"| {name} {p}->{q} | centred RMSE mm | {e_direct:.1f} | {e_map:.1f} | "
            f"{t1 - t0:.0f} / {t2 - t1:.0f} |",
            flush=True,
        )
    mapping, vertices, faces = maps["smpl_demo"]
    for i, s in SMPL_PAIRS:
        t0 = time.perf_counter()
        direct = transfer(model, vertices[i], vertices[s][None], faces=faces)[0]
        t1 = time.perf_counter()
        mapped = through(model, mapping, vertices[i], vertices[s], faces)
        t2 = time.perf_counter()
        target = volume(vertices[i], faces)
        err = [100 * (volume(x, faces) / target - 1) for x in (direct, mapped)]
        print(
            f"| smpl {i}->{s} ({1e3 * target:.0f} L onto {1e3 * volume(vertices[s], faces):.0f} L) "
            f"| volume error % | {err[0]:+.1f} | {err[1]:+.1f} | {t1 - t0:.0f} / {t2 - t1:.0f} |",
            flush=True,
        )


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--external",
        default=str(pathlib.Path(__file__).resolve().parents[2] / "shared" / "external"),
    )
    parser.add_argument(
        "--transfer", action="store_true", help="also run the shipped model on a few pairs"
    )
    parser.add_argument(
        "--synthetic", action="store_true", help="only anny given on another meshing"
    )
    parser.add_argument(
        "--posed", action="store_true", help="also register to posed meshes and compare"
    )
    parser.add_argument(
        "--cache",
        help="template cache folder (default: a fresh temporary one, so timings are real)",
    )
    args = parser.parse_args(argv)
    if args.synthetic:
        synthetic()
        return
    folder = pathlib.Path(args.external)
    if not (folder / "smpl_demo.npz").exists():
        print(f"bench_register: {folder} has no external meshes; skipped")
        return
    os.environ["SST_CACHE"] = args.cache or tempfile.mkdtemp(prefix="sst_register_")
    maps = registration(folder)
    if args.posed:
        posed(maps)
    if args.transfer:
        transfers(maps)


if __name__ == "__main__":
    main()
