"""sst-eval: the Table-1 report over every split, in-process and as a subprocess."""

import csv
import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from sst_core.checkpoint import read_checkpoint, save_checkpoint
from sst_core.cli.eval import main
from sst_core.corpus import SPLITS, Corpus
from sst_core.errors import InputError
from sst_core.evaluate import REPORT_FILES, evaluate, parse_method, write_report
from sst_core.identities import DETAIL_IDENTITIES
from sst_core.metrics import hausdorff_batch, pmd, rmse
from sst_core.train import TrainConfig, Trainer


@pytest.fixture(scope="session")
def checkpoints(tiny_corpus, tmp_path_factory):
    """Two-step runs of the paper's network (with D) and of NPT, tiny preset."""
    root = tmp_path_factory.mktemp("runs")
    paths = {}
    for name, method, disc in (("proposed_with_d", "sst", True), ("npt", "npt", False)):
        config = TrainConfig(
            corpus=str(tiny_corpus), out=str(root / name), preset="tiny", method=method,
            steps=2, batch=2, max_vertices=128, warmup=1, dist_vertices=32, val_every=2,
            val_triplets=4, ckpt_every=2, discriminator=disc,
        )  # fmt: skip
        Trainer(config).fit(progress=False)
        paths[name] = root / name / "last.pt"
    return paths


@pytest.fixture(autouse=True)
def _no_external_folder(monkeypatch, tmp_path):
    """The real ``shared/external`` is slow to check: every test here sees none."""
    monkeypatch.setenv("SST_EXTERNAL", str(tmp_path / "no_external"))


def _args(corpus, checkpoints, out, *extra):
    methods = [a for n, p in checkpoints.items() for a in ("--method", f"{n}={p}")]
    return ["--corpus", str(corpus), *methods, "--copy-floor", "--out", str(out),
            "--no-external", *extra]  # fmt: skip


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("sst-eval: error: "), err
    return err[0]


@pytest.fixture(scope="module")
def report_dir(tiny_corpus, checkpoints, tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    assert main(_args(tiny_corpus, checkpoints, out, "--batch", "3")) == 0
    return out


def test_writes_the_four_files_with_the_json_structure(report_dir, checkpoints, tiny_corpus):
    assert sorted(p.name for p in report_dir.iterdir()) == sorted(REPORT_FILES)
    report = json.loads((report_dir / "report.json").read_text())
    assert set(report["methods"]) == {"proposed_with_d", "npt", "copy_input"}
    for by_split in report["methods"].values():
        assert list(by_split) == list(SPLITS)
        for m in by_split.values():
            assert m["rmse_m"] > 0 and m["hausdorff_m"] >= m["rmse_m"] and m["pmd_m2"] >= 0
            assert 0 < m["rmse_centred_m"] <= m["rmse_m"] + 1e-9  # the centroid is optimal
            assert m["n_triplets"] == 8 and m["n_seeds"] == 1 and m["rmse_m_std"] is None
        detail = by_split["detail"]
        assert detail["detail_rmse_m"] > 0
        assert set(detail["per_identity"]) <= {i.name for i in DETAIL_IDENTITIES}
    assert set(report["ms_per_frame"]) == set(report["methods"])
    assert all(v >= 0 for v in report["ms_per_frame"].values())
    meta = report["meta"]
    assert meta["corpus"]["digest"] == Corpus(tiny_corpus).manifest["digest"]
    assert meta["date"]
    for name, path in checkpoints.items():
        (c,) = meta["checkpoints"][name]
        assert c["step"] == 2 and len(c["sha256"]) == 64 and c["same_corpus"]
        assert c["method"] == read_checkpoint(path)["method"]
    ratio = report["ratios_vs_npt"]["val_unseen_identity"]["proposed_with_d"]["rmse"]
    by = report["methods"]
    assert ratio == pytest.approx(
        by["proposed_with_d"]["val_unseen_identity"]["rmse_m"]
        / by["npt"]["val_unseen_identity"]["rmse_m"]
    )


def test_markdown_csv_and_png(report_dir):
    md = (report_dir / "report.md").read_text()
    assert "## val_unseen_identity" in md and "| method | RMSE | centred RMSE |" in md
    assert "detail RMSE" in md
    assert all(f"| {name} |" in md for name in ("proposed_with_d", "npt", "copy_input"))
    assert "Ratios to NPT on val_unseen_identity" in md
    rows = list(csv.DictReader((report_dir / "report.csv").open()))
    assert len(rows) == 3 * len(SPLITS)
    report = json.loads((report_dir / "report.json").read_text())
    row = next(r for r in rows if r["method"] == "npt" and r["split"] == "detail")
    assert float(row["rmse_m"]) == pytest.approx(report["methods"]["npt"]["detail"]["rmse_m"])
    assert (report_dir / "report.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_copy_floor_equals_the_metrics_of_the_pose(tiny_corpus):
    report = evaluate(tiny_corpus, {}, copy_floor=True, progress=False)
    corpus = Corpus(tiny_corpus)
    for split in SPLITS:
        t = corpus.eval_triplets(split)
        got = report.methods["copy_input"][split]
        assert got["rmse_m"] == pytest.approx(float(np.mean(rmse(t.pose, t.gt))))
        assert got["hausdorff_m"] == pytest.approx(float(np.mean(hausdorff_batch(t.pose, t.gt))))
        assert got["pmd_m2"] == pytest.approx(np.mean([pmd(p, g) for p, g in zip(t.pose, t.gt)]))


def test_no_overwrite_without_force(report_dir, tiny_corpus, capsys):
    before = {p.name: p.read_bytes() for p in report_dir.iterdir()}
    assert main(["--corpus", str(tiny_corpus), "--copy-floor", "--out", str(report_dir)]) == 2
    assert "exists; pass --force" in _one_error_line(capsys)
    assert {p.name: p.read_bytes() for p in report_dir.iterdir()} == before


def test_force_overwrites(tiny_corpus, tmp_path):
    args = ["--corpus", str(tiny_corpus), "--copy-floor", "--out", str(tmp_path)]
    args += ["--splits", "train", "--no-external"]
    assert main(args) == 0
    assert main([*args, "--force"]) == 0
    report = json.loads((tmp_path / "report.json").read_text())
    assert list(report["methods"]["copy_input"]) == ["train"]
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(REPORT_FILES)


@pytest.mark.parametrize(
    "method, message",
    [
        ("npt=/no/such/file.pt", "no such checkpoint file"),
        ("npt", "expected NAME=CHECKPOINT"),
        ("=x.pt", "expected NAME=CHECKPOINT"),
    ],
)
def test_bad_method_is_one_line_and_writes_nothing(tiny_corpus, tmp_path, capsys, method, message):
    out = tmp_path / "out"
    assert main(["--corpus", str(tiny_corpus), "--method", method, "--out", str(out)]) == 2
    assert message in _one_error_line(capsys)
    assert not out.exists()


def test_nothing_to_evaluate_and_bad_corpus(tiny_corpus, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["--corpus", str(tiny_corpus), "--out", str(out)]) == 2
    assert "nothing to evaluate" in _one_error_line(capsys)
    assert main(["--corpus", str(tmp_path / "none"), "--copy-floor", "--out", str(out)]) == 2
    assert "no corpus here" in _one_error_line(capsys)
    assert not out.exists()


def test_duplicate_or_reserved_names(tiny_corpus, checkpoints, tmp_path, capsys):
    out = tmp_path / "out"
    npt = f"npt={checkpoints['npt']}"
    args = ["--corpus", str(tiny_corpus), "--method", npt, "--method", npt, "--out", str(out)]
    assert main(args) == 2
    assert "given twice" in _one_error_line(capsys)
    args = ["--corpus", str(tiny_corpus), "--method", f"copy_input={checkpoints['npt']}"]
    assert main([*args, "--copy-floor", "--out", str(out)]) == 2
    assert "taken by --copy-floor" in _one_error_line(capsys)
    assert not out.exists()


def test_checkpoint_of_another_topology_is_evaluated(tiny_corpus, checkpoints, tmp_path):
    """Trained on 12,272 vertices, run on the corpus's 615: the topology is information."""
    data = read_checkpoint(checkpoints["npt"])
    data["n_vertices"], data["topology"] = 12272, "notoes"
    other = save_checkpoint(tmp_path / "other.pt", data)
    out = tmp_path / "out"
    args = ["--corpus", str(tiny_corpus), "--method", f"npt={other}", "--out", str(out)]
    assert main(args) == 0
    report = json.loads((out / "report.json").read_text())
    assert report["meta"]["checkpoints"]["npt"][0]["n_vertices"] == 12272


def test_parse_method():
    name, paths = parse_method("proposed_with_d=runs/d/last.pt")
    assert name == "proposed_with_d" and [p.name for p in paths] == ["last.pt"]
    name, paths = parse_method("npt=a/s0.pt, b/s1.pt")
    assert [str(p) for p in paths] == ["a/s0.pt", "b/s1.pt"]
    with pytest.raises(InputError):
        parse_method("npt=a.pt,")
    with pytest.raises(InputError):
        parse_method("no-equals-sign")


def test_write_report_refuses_existing_files(tiny_corpus, tmp_path):
    report = evaluate(tiny_corpus, {}, copy_floor=True, splits=["train"], progress=False)
    write_report(report, tmp_path)
    with pytest.raises(InputError, match="exists"):
        write_report(report, tmp_path)


def test_console_script_as_a_subprocess(tmp_path):
    out = tmp_path / "out"
    args = ["--corpus", str(tmp_path), "--method", "npt=/no/such.pt", "--out", str(out)]
    proc = subprocess.run(
        [sys.executable, "-m", "sst_core.cli.eval", *args], capture_output=True, text=True
    )
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "sst-eval: error:" in proc.stderr
    assert not out.exists()


def test_timing_is_per_frame(tiny_corpus, checkpoints):
    report = evaluate(tiny_corpus, {"npt": checkpoints["npt"]}, copy_floor=True,
                      splits=["train"], batch_size=8, progress=False)  # fmt: skip
    assert report.ms_per_frame["npt"] > report.ms_per_frame["copy_input"]
    assert report.meta["timing"]["batch_size"] == 8
    assert report.meta["timing"]["torch_threads"] == torch.get_num_threads()


def test_seeds_are_averaged_with_their_spread(tiny_corpus, checkpoints):
    both = [checkpoints["proposed_with_d"], checkpoints["npt"]]
    report = evaluate(tiny_corpus, {"two": both}, copy_floor=False, progress=False,
                      splits=("val_unseen_identity",))  # fmt: skip
    alone = {
        name: evaluate(tiny_corpus, {name: [path]}, copy_floor=False, progress=False,
                       splits=("val_unseen_identity",)).methods[name]["val_unseen_identity"]
        for name, path in checkpoints.items()
    }  # fmt: skip
    got = report.methods["two"]["val_unseen_identity"]
    values = [alone["proposed_with_d"]["rmse_m"], alone["npt"]["rmse_m"]]
    assert got["rmse_m"] == pytest.approx(np.mean(values))
    assert got["rmse_m_std"] == pytest.approx(np.std(values, ddof=1))
    assert got["n_seeds"] == 2


def test_detail_rmse_is_the_rmse_over_garment_vertices(tiny_corpus):
    from sst_core.metrics import masked_rmse

    corpus = Corpus(tiny_corpus)
    t = corpus.eval_triplets("detail")
    pred = t.pose  # the copy floor
    mask = corpus.garment_offsets(t.target) > 0.005
    naive = []
    for p, g, m in zip(pred.numpy(), t.gt.numpy(), mask.numpy()):
        naive.append(np.sqrt(np.mean([np.sum((p[v] - g[v]) ** 2) for v in np.flatnonzero(m)])))
    np.testing.assert_allclose(masked_rmse(pred, t.gt, mask), naive, rtol=1e-6)
    report = evaluate(tiny_corpus, {}, copy_floor=True, progress=False, splits=("detail",))
    assert report.methods["copy_input"]["detail"]["detail_rmse_m"] == pytest.approx(
        float(np.mean(naive))
    )


def test_external_checks_and_the_foreign_template(tiny_corpus, tmp_path, capsys):
    """By default sst-eval adds the two held-out splits; an absent external folder is one line."""
    from sst_core.heldout import BUILD_SPLIT, FOREIGN_FROM, FOREIGN_SPLIT, build_triplets
    from sst_core.meshing import EVAL_SEED

    out = tmp_path / "out"
    args = ["--corpus", str(tiny_corpus), "--copy-floor", "--arap", "--out", str(out),
            "--splits", "val_unseen_identity"]  # fmt: skip
    assert main(args) == 0
    notes = [line for line in capsys.readouterr().err.splitlines() if "external" in line]
    assert len(notes) == 1 and "no external meshes at" in notes[0] and "skipped" in notes[0]
    report = json.loads((out / "report.json").read_text())
    ext = report["external"]
    assert "no_external" in ext["skipped"]
    foreign = ext[FOREIGN_SPLIT]
    assert foreign["from_split"] == FOREIGN_FROM and foreign["meshing"]["seed"] == EVAL_SEED
    for name in ("copy_input", "arap"):
        by_split = report["methods"][name]
        assert list(by_split) == ["val_unseen_identity", FOREIGN_SPLIT, BUILD_SPLIT]
        for split in (FOREIGN_SPLIT, BUILD_SPLIT):
            m = ext[split]["methods"][name]
            assert m["rmse_m"] == by_split[split]["rmse_m"] > 0
            assert m["ratio_to_val_unseen_identity"] == pytest.approx(
                m["rmse_m"] / by_split["val_unseen_identity"]["rmse_m"]
            )
    # the copy floor on the foreign template is that of the resampled triplets
    from sst_core.heldout import foreign_triplets

    triplets, meshing = foreign_triplets(Corpus(tiny_corpus))
    assert triplets.pose.shape[1] == meshing.n_vertices != Corpus(tiny_corpus).n_vertices
    copy = report["methods"]["copy_input"][FOREIGN_SPLIT]["rmse_m"]
    assert copy == pytest.approx(float(np.mean(rmse(triplets.pose, triplets.gt))), rel=1e-5)
    held_out = build_triplets(Corpus(tiny_corpus))  # the builds are in the ground truth
    copy = report["methods"]["copy_input"][BUILD_SPLIT]["rmse_m"]
    assert copy == pytest.approx(float(np.mean(rmse(held_out.pose, held_out.gt))), rel=1e-5)
    md = (out / "report.md").read_text()
    assert "## External checks" in md and f"## {FOREIGN_SPLIT}" in md
    assert f"## {BUILD_SPLIT}" in md
    assert main([*args, "--force", "--no-external"]) == 0
    assert "external" not in json.loads((out / "report.json").read_text())
