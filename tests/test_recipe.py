"""The shipped recipe (recipes/shipped.toml) end to end at a tiny budget, and its checks."""

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from sst_core.checkpoint import load_checkpoint, read_checkpoint
from sst_core.cli.train import main
from sst_core.corpus import Corpus
from sst_core.errors import InputError
from sst_core.recipe import keep_state, read_recipe, stage_config
from sst_core.residual import BaseResidual
from sst_core.transfer import transfer

SHIPPED = Path(__file__).resolve().parents[1] / "recipes" / "shipped.toml"
STAGES = ["deposer", "generator", "finetune", "templates"]


def _tiny(steps: int) -> list:
    """Every stage at a tiny budget: the tiny preset, ``steps`` steps, a few vertices."""
    return ["--preset", "tiny", "--steps", str(steps), "--minutes", "0", "--batch", "2",
            "--max-vertices", "128", "--dist-vertices", "64", "--warmup", "1",
            "--val-every", "1000", "--val-triplets", "2", "--ckpt-every", "1",
            "--log-every", "1", "--threads", "1"]  # fmt: skip


def _steps(run: Path, stage: str) -> list:
    lines = (run / stage / "log.jsonl").read_text().splitlines()
    return [r["step"] for r in map(json.loads, lines) if "rec" in r]


def test_the_shipped_recipe_lists_every_stage_each_from_an_earlier_one(tmp_path):
    recipe = read_recipe(SHIPPED)
    assert [name for name, _ in recipe.stages] == STAGES
    assert (recipe.export_stage, recipe.export_path) == ("templates", "sst_pretrained.pt")
    assert recipe.corpus.topology == "notoes" and recipe.corpus.seed == 0
    configs = {name: stage_config(v, name, tmp_path, "corpus") for name, v in recipe.stages}
    for config in configs.values():
        config.check()
    assert configs["deposer"].task == "depose" and not configs["deposer"].init
    assert configs["generator"].init == ""  # from scratch, but for the frozen de-poser
    assert configs["generator"].deposer == str(tmp_path / "deposer" / "last.pt")
    assert configs["finetune"].init == str(tmp_path / "generator" / "last.pt")
    assert configs["templates"].init == str(tmp_path / "finetune" / "last.pt")
    assert configs["templates"].mapped_share > 0 and configs["templates"].meshing_share > 0
    shipped = read_checkpoint(SHIPPED.parents[1] / "sst_core" / "assets" / "sst_pretrained.pt")
    for key in ("base_rotations", "context", "normals"):  # the shipped model's design
        assert list(np.atleast_1d(getattr(configs["templates"], key))) == list(
            np.atleast_1d(shipped["model_config"][key])
        ), key
    assert shipped["deposer"]["model_config"]["base_rotations"] == configs["deposer"].base_rotations
    half = stage_config(dict(recipe.stages)["templates"], "templates", tmp_path, "corpus", 0.5)
    assert (half.minutes, half.steps) == (60.0, 15000)  # --scale 0.5


@pytest.mark.slow
def test_the_shipped_recipe_runs_end_to_end_resumably_at_a_tiny_budget(
    tiny_corpus, tmp_path, capsys
):
    run = tmp_path / "shipped"
    argv = ["--recipe", str(SHIPPED), "--out", str(run), "--corpus", str(tiny_corpus)]
    assert main(argv + _tiny(2)) == 0
    model_path = run / "sst_pretrained.pt"
    assert capsys.readouterr().out.strip() == f"wrote {model_path}"
    for stage in STAGES:  # one resumable state per stage
        assert [p.name for p in (run / stage).glob("*.pt")] == ["last.pt"]
        assert _steps(run, stage) == [1, 2]
    last = read_checkpoint(run / "templates" / "last.pt")["train_config"]
    assert last["init"] == str(run / "finetune" / "last.pt") and last["threads"] == 1
    # the model loads from the file alone, with its de-poser, and transfers
    model = load_checkpoint(model_path)
    assert isinstance(model, BaseResidual) and isinstance(model.deposer, BaseResidual)
    assert model.config.base_rotations == "fitted" and model.config.context == (0.025, 0.05)
    corpus = Corpus(tiny_corpus)
    t = corpus.eval_triplets("val_unseen_identity", 2)
    out = transfer(model, t.identity[0].numpy(), t.pose.numpy(), faces=corpus.faces)
    assert out.shape == tuple(t.pose.shape) and np.isfinite(out).all()

    # the state carried to another machine: in full while the recipe's budget is not
    # spent, a finished stage without its optimiser and discriminator
    kept = tmp_path / "kept"
    assert main(["--recipe", str(SHIPPED), "--out", str(run), "--keep-state", str(kept)]) == 0
    assert "wrote 8 files" in capsys.readouterr().out
    for stage in STAGES:
        assert read_checkpoint(kept / stage / "last.pt").keys() == read_checkpoint(
            run / stage / "last.pt").keys()  # fmt: skip
    slim = keep_state(read_recipe(SHIPPED), run, tmp_path / "slim", scale=1e-6)
    deposer = read_checkpoint(tmp_path / "slim" / "deposer" / "last.pt")
    assert len(slim) == 8 and not {"g_opt", "d_opt", "discriminator"} & deposer.keys()
    assert all(torch.equal(v, read_checkpoint(run / "deposer" / "last.pt")["generator"][k])
               for k, v in deposer["generator"].items())  # fmt: skip
    # a stage that only a finished later stage started from keeps no weights
    for stage in ("generator", "finetune"):
        dropped = tmp_path / "slim" / stage / "last.pt"
        assert read_checkpoint(dropped, weights=False)["step"] == 2
        with pytest.raises(InputError, match="kept without its weights"):
            read_checkpoint(dropped)
        assert dropped.stat().st_size < 0.1 * (run / stage / "last.pt").stat().st_size
    assert "generator" in read_checkpoint(tmp_path / "slim" / "templates" / "last.pt")
    elsewhere = tmp_path / "elsewhere"
    shutil.copytree(kept, elsewhere)
    moved = ["--recipe", str(SHIPPED), "--out", str(elsewhere), "--corpus", str(tiny_corpus)]

    # rerun: every stage finished, nothing trains again
    stamps = {p: p.stat().st_mtime_ns for p in run.glob("*/last.pt")}
    assert main(argv + _tiny(2)) == 0
    assert {p: p.stat().st_mtime_ns for p in run.glob("*/last.pt")} == stamps
    # a larger budget: each stage goes on from its own last.pt, its log without repeats
    assert main(argv + _tiny(3)) == 0
    for stage in STAGES:
        assert _steps(run, stage) == [1, 2, 3]
        assert read_checkpoint(run / stage / "last.pt")["step"] == 3
    # the kept state, copied elsewhere, goes on to the same weights
    assert main(moved + _tiny(3)) == 0
    for stage in STAGES:
        assert _steps(elsewhere, stage) == [1, 2, 3]
        here = read_checkpoint(run / stage / "last.pt")["generator"]
        there = read_checkpoint(elsewhere / stage / "last.pt")["generator"]
        assert all(torch.equal(here[k], there[k]) for k in here), stage
    # a state kept small (every stage finished at its budget) exports from where it lies,
    # with its own de-poser, and refuses to train further
    small = tmp_path / "small"
    keep_state(read_recipe(SHIPPED), run, tmp_path / "kept_small", scale=1e-6)
    shutil.copytree(tmp_path / "kept_small", small)
    shutil.rmtree(elsewhere)  # the configurations kept name it: it must not be read
    again = ["--recipe", str(SHIPPED), "--out", str(small), "--corpus", str(tiny_corpus)]
    assert main(again + _tiny(3)) == 0
    exported = load_checkpoint(small / "sst_pretrained.pt")
    deposer = read_checkpoint(run / "deposer" / "last.pt")["generator"]
    assert all(torch.equal(v, deposer[k]) for k, v in exported.deposer.state_dict().items())
    capsys.readouterr()
    assert main(again + _tiny(4)) == 2
    assert "kept without its optimiser" in capsys.readouterr().err


@pytest.mark.parametrize(
    "text, message",
    [
        ("[[stage]]\nname = 'a'\ninit = 'stage:b'\n[[stage]]\nname = 'b'\n"
         "[export]\nstage = 'b'\npath = 'm.pt'\n", "init must name an earlier stage"),
        ("[[stage]]\nname = 'a'\ninit = 'runs/x/last.pt'\n[export]\nstage = 'a'\npath = 'm.pt'\n",
         "init must name an earlier stage"),
        ("[[stage]]\nname = 'a'\necho = 4\n[export]\nstage = 'a'\npath = 'm.pt'\n",
         "unknown key(s) echo"),
        ("[defaults]\ncorpus = 'c'\n[[stage]]\nname = 'a'\n[export]\nstage = 'a'\npath = 'm.pt'\n",
         "unknown key(s) corpus"),
        ("[[stage]]\nname = 'a'\n[export]\nstage = 'z'\npath = 'm.pt'\n", "[export] needs"),
        ("[defaults]\nlr = 1e-3\n", "no [[stage]]"),
        ("[[stage]]\nname = 'a'\n[[stage]]\nname = 'a'\n", "needs a name of its own"),
        ("stage = [", "not TOML"),
    ],
)  # fmt: skip
def test_a_recipe_that_cannot_run_is_refused_in_one_line(tmp_path, text, message):
    path = tmp_path / "recipe.toml"
    path.write_text(text)
    with pytest.raises(InputError, match=re.escape(message)):
        read_recipe(path)


def test_an_option_a_stage_cannot_take_is_refused_beside_a_recipe(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["--recipe", str(SHIPPED), "--out", str(out), "--w-edge", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == (
        f"sst-train: error: {SHIPPED}: --w-edge is not a stage setting: set it in the recipe"
    )
    assert not out.exists()
