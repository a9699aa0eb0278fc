import json
import subprocess
import sys

import pytest

from sst_core.cli.data import main
from sst_core.io import read_mesh, read_sequence

TOPO = ["--topology", "notoes_collapse5pc"]


def test_list_json(capsys):
    assert main(["list", "--json"]) == 0
    table = json.loads(capsys.readouterr().out)
    assert {"name", "split", "phenotype"} <= set(table["identities"][0])
    assert {"name", "split", "frames", "fps"} <= set(table["motions"][0])
    assert len(table["motions"]) >= 26
    assert sum(m["split"] == "train" for m in table["motions"]) == 21
    splits = {i["split"] for i in table["identities"]}
    assert splits == {"train", "val", "detail"}


def test_export_layout(tmp_path):
    out = tmp_path / "ex"
    args = ["export", "--source", "train_00", "--motion", "walk", "--target", "val_tall",
            "--out", str(out), "--frames", "5", *TOPO]  # fmt: skip
    assert main(args) == 0
    identity = read_mesh(out / "identity.ply")
    seq = read_sequence(out / "seq")
    gt = read_sequence(out / "gt")
    assert identity.vertices.shape == (615, 3)
    assert seq.vertices.shape == gt.vertices.shape == (5, 615, 3)
    assert [p.name for p in seq.paths] == [f"frame_{t:04d}.ply" for t in range(5)]
    # the tall target is taller than the source in every frame
    assert (gt.vertices[..., 2].max(1) > seq.vertices[..., 2].max(1)).all()


def test_demo_writes_the_default_example(tmp_path):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), *TOPO]) == 0
    assert len(read_sequence(out / "seq").paths) >= 30
    assert (out / "gt").is_dir() and (out / "identity.ply").exists()


@pytest.mark.parametrize(
    "flag,value,word",
    [("--source", "nobody", "identity"), ("--motion", "moonwalk", "motion"),
     ("--target", "nobody", "identity")],
)  # fmt: skip
def test_unknown_names_exit_2_and_list_valid_ones(tmp_path, capsys, flag, value, word):
    args = {"--source": "train_00", "--motion": "walk", "--target": "val_tall"}
    args[flag] = value
    argv = ["export", *[x for kv in args.items() for x in kv], "--out", str(tmp_path / "x"), *TOPO]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert f"unknown {word} '{value}'" in err and "valid:" in err
    assert not (tmp_path / "x").exists()


def test_existing_output_is_kept_without_force(tmp_path, capsys):
    out = tmp_path / "ex"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    argv = ["export", "--source", "train_00", "--motion", "walk", "--target", "val_tall",
            "--out", str(out), "--frames", "2", *TOPO]  # fmt: skip
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "--force" in err and str(out) in err
    assert (out / "keep.txt").read_text() == "mine" and len(list(out.iterdir())) == 1
    assert main([*argv, "--force"]) == 0
    assert not (out / "keep.txt").exists() and (out / "identity.ply").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no staging left


def test_console_script_exit_status(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "sst_core.cli.data", "export", "--source", "x", "--motion",
         "walk", "--target", "val_tall", "--out", str(tmp_path / "o")],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert proc.stderr.startswith("sst-data: error: unknown identity 'x'")
