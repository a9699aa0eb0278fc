"""The shipped model: it loads from the package, is small, and really transfers shape."""

import numpy as np
import pytest
import torch

import sst_core
from sst_core.demo import DEMO, demo_arrays, ensure_demo
from sst_core.metrics import rmse
from sst_core.motions import get_motion
from sst_core.transfer import pretrained_path


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    return demo_arrays(ensure_demo(tmp_path_factory.mktemp("demo")))


def test_shipped_checkpoint_is_small_fp32_and_complete():
    path = pretrained_path()
    assert path.stat().st_size <= 25 * 2**20
    data = torch.load(path, map_location="cpu", weights_only=False)
    assert {
        "model_config",
        "topology",
        "n_vertices",
        "step",
        "corpus",
        "metrics",
        "normalisation",
    } <= set(data)
    assert all(v.dtype == torch.float32 for v in data["generator"].values())
    assert "g_opt" not in data and "discriminator" not in data  # stripped for inference


def test_loads_as_the_default_topology():
    model = sst_core.load_pretrained()
    assert model.checkpoint.topology == "notoes" and model.checkpoint.n_vertices == 12272
    assert not model.training


def test_demo_is_unseen_identity_and_held_out_motion(demo):
    assert DEMO["target"].startswith("val_")
    assert get_motion(DEMO["motion"]).split == "heldout"
    assert demo["seq"].shape == demo["gt"].shape == (DEMO["frames"], 12272, 3)


def test_beats_the_copy_floor_by_three_times_on_the_demo(demo):
    model = sst_core.load_pretrained()
    out = sst_core.transfer(model, demo["identity"], demo["seq"], faces=demo["faces"])
    ours = float(np.mean(rmse(out, demo["gt"])))
    floor = float(np.mean(rmse(demo["seq"], demo["gt"])))
    print(f"demo RMSE: model {ours * 1000:.1f} mm, copy floor {floor * 1000:.1f} mm")
    assert ours * 3 <= floor


def test_moved_and_turned_inputs_give_the_same_transfer(demo):
    """Translation and heading do not matter, by construction (to 0.25 mm).

    The moving body is fitted once, from frame 0, and the float32 rounding of coordinates
    moved or turned changes a few of its canonical coordinates by a rounding step of the
    fit's input: 0.16 mm moved and 0.11 mm turned measured here, 0.13 mm on six frames in
    ``bench/bench_transfer.py --invariance`` (0.1 mm is the target, not met).
    """
    from sst_core.frames import rotation_z

    model = sst_core.load_pretrained()
    seq, identity, faces = demo["seq"][:3], demo["identity"], demo["faces"]
    out = sst_core.transfer(model, identity, seq, faces=faces)
    shift = np.array([0.4, -1.1, -0.9], np.float32)
    moved = sst_core.transfer(model, identity + 2 * shift, seq + shift, faces=faces)
    assert np.abs(moved - shift - out).max() < 2.5e-4
    turn = rotation_z(torch.tensor([1.9]))[0].numpy().T  # row vectors times R^T
    other = rotation_z(torch.tensor([-0.6]))[0].numpy().T
    turned = sst_core.transfer(model, identity @ other, seq @ turn, faces=faces)
    assert np.abs(turned - out @ turn).max() < 2.5e-4


def test_beats_its_own_geometric_base_on_the_demo(demo):
    """Training earned its keep: the shipped model is better than the base it corrects."""
    from sst_core.residual import BaseResidual

    model = sst_core.load_pretrained()
    assert isinstance(model, BaseResidual)
    base_only = BaseResidual(model.config).eval()  # every head at zero: the base alone
    base_only.reference = model.reference  # de-posing the poses (and any posed identity)
    base_only.attach_deposer(model.deposer)  # as the model does
    seq, identity, faces = demo["seq"][::6], demo["identity"], demo["faces"]
    gt = demo["gt"][::6]
    ours = float(np.mean(rmse(sst_core.transfer(model, identity, seq, faces=faces), gt)))
    base = float(np.mean(rmse(sst_core.transfer(base_only, identity, seq, faces=faces), gt)))
    print(f"demo RMSE, every 6th frame: model {ours * 1000:.1f} mm, its base {base * 1000:.1f} mm")
    assert ours <= 0.8 * base
