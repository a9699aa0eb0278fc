"""sst-transfer: outputs, determinism, every bad-input path (one line, exit 2, no writes)."""

import shutil
import subprocess
import sys

import numpy as np
import pytest
import trimesh

from sst_core.body import Identity
from sst_core.checkpoint import load_checkpoint
from sst_core.cli.transfer import main
from sst_core.io import read_mesh, read_sequence, write_mesh, z_up_to_y_up
from sst_core.transfer import transfer


def run(capsys, *argv):
    status = main([str(a) for a in argv])
    return status, capsys.readouterr().err.strip()


def test_writes_one_mesh_per_frame_and_matches_the_api(
    tiny_example, tiny_checkpoint, tmp_path, capsys
):
    out = tmp_path / "out"
    status, err = run(capsys, tiny_example.identity, tiny_example.seq, "-o", out,
                      "--checkpoint", tiny_checkpoint, "--batch", "4")  # fmt: skip
    assert status == 0, err
    seq = read_sequence(tiny_example.seq)
    assert sorted(p.name for p in out.iterdir()) == [p.name for p in seq.paths]
    # an untrained model's output need not look human, so read it without the body checks
    written = [trimesh.load(out / p.name, process=False) for p in seq.paths]
    np.testing.assert_array_equal(written[0].faces, seq.faces)
    model = load_checkpoint(tiny_checkpoint)
    expected = transfer(model, read_mesh(tiny_example.identity).vertices, seq.vertices)
    np.testing.assert_allclose(np.stack([w.vertices for w in written]), expected, atol=1e-4)
    assert "sst-transfer" in err  # the progress bar


def test_deterministic(tiny_example, tiny_checkpoint, tmp_path, capsys):
    for name in ("a", "b"):
        assert run(capsys, tiny_example.identity, tiny_example.seq, "-o", tmp_path / name,
                   "--checkpoint", tiny_checkpoint)[0] == 0  # fmt: skip
    for f in (tmp_path / "a").iterdir():
        assert f.read_bytes() == (tmp_path / "b" / f.name).read_bytes()


def test_existing_output_needs_force(tiny_example, tiny_checkpoint, tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "frame_0000.ply").write_text("precious")
    status, err = run(capsys, tiny_example.identity, tiny_example.seq, "-o", out,
                      "--checkpoint", tiny_checkpoint)  # fmt: skip
    assert status == 2 and "--force" in err and len(err.splitlines()) == 1
    assert (out / "frame_0000.ply").read_text() == "precious"
    status, _ = run(capsys, tiny_example.identity, tiny_example.seq, "-o", out,
                    "--checkpoint", tiny_checkpoint, "--force")  # fmt: skip
    assert status == 0
    assert trimesh.load(out / "frame_0000.ply", process=False).vertices.shape == (615, 3)


def on_screen(stderr: str) -> list:
    """The lines a terminal shows: a carriage return overwrites, a cleared bar is gone."""
    lines = (line.rsplit("\r", 1)[-1].strip() for line in stderr.split("\n"))
    return [line for line in lines if line]


def bad_sequence(tmp_path, tiny_example, kind):
    seq = tmp_path / f"seq_{kind}"
    shutil.copytree(tiny_example.seq, seq)
    frame = seq / "frame_0003.ply"
    if kind == "truncated":
        frame.write_bytes(frame.read_bytes()[:500])
    elif kind == "vertex_count":
        m = trimesh.load(frame, process=False)
        trimesh.Trimesh(m.vertices[:600], m.faces[(m.faces < 600).all(1)], process=False).export(
            frame
        )
    elif kind == "nan":
        m = trimesh.load(frame, process=False)
        v = np.array(m.vertices)
        v[5] = np.nan
        trimesh.Trimesh(v, m.faces, process=False).export(frame)
    elif kind == "millimetres":
        for f in seq.iterdir():
            m = trimesh.load(f, process=False)
            trimesh.Trimesh(np.array(m.vertices) * 1000, m.faces, process=False).export(f)
    elif kind == "empty":
        shutil.rmtree(seq)
        seq.mkdir()
    return seq, frame


@pytest.mark.parametrize(
    "kind,words",
    [("truncated", "frame_0003.ply"), ("vertex_count", "600 vertices"), ("nan", "non-finite"),
     ("millimetres", "millimetres"), ("empty", "empty")],
)  # fmt: skip
def test_bad_sequences_exit_2_and_write_nothing(
    tiny_example, tiny_checkpoint, tmp_path, capsys, kind, words
):
    seq, _ = bad_sequence(tmp_path, tiny_example, kind)
    out = tmp_path / "out"
    status, err = run(
        capsys, tiny_example.identity, seq, "-o", out, "--checkpoint", tiny_checkpoint
    )
    assert status == 2
    shown = on_screen(err)
    assert len(shown) == 1 and shown[0].startswith("sst-transfer: error: ")
    assert words in shown[0]
    assert not out.exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_any_topology_in_correspondence_is_accepted(tiny_example, tmp_path, capsys):
    """The shipped model was trained at 12,272 vertices; a 615-vertex pair still runs."""
    status, _ = run(capsys, tiny_example.identity, tiny_example.seq, "-o", tmp_path / "o")
    assert status == 0
    assert len(list((tmp_path / "o").iterdir())) == len(list(tiny_example.seq.iterdir()))


def test_identity_and_sequence_counts_differ(tiny_example, tmp_path, capsys):
    """Different vertex counts: one line naming both counts, exit 2, nothing written."""
    from sst_core.body import get_body

    other = get_body("notoes_collapse10pc")
    big = other.neutral_vertices([Identity("x", {})])[0].numpy()  # (1229, 3)
    identity = write_mesh(tmp_path / "big.ply", big, other.faces)
    status, err = run(capsys, identity, tiny_example.seq, "-o", tmp_path / "o")
    assert status == 2
    shown = on_screen(err)
    assert len(shown) == 1 and "615" in shown[0] and "1,229" in shown[0] and "big.ply" in shown[0]
    assert not (tmp_path / "o").exists()


def test_missing_inputs(tiny_example, tiny_checkpoint, tmp_path, capsys):
    status, err = run(capsys, tmp_path / "nope.ply", tiny_example.seq, "-o", tmp_path / "o",
                      "--checkpoint", tiny_checkpoint)  # fmt: skip
    assert status == 2 and "nope.ply" in err
    status, err = run(capsys, tiny_example.identity, tiny_example.seq, "-o", tmp_path / "o",
                      "--checkpoint", tmp_path / "missing.pt")  # fmt: skip
    assert status == 2 and "missing.pt" in err
    assert not (tmp_path / "o").exists()


def test_console_script_has_no_traceback(tiny_example, tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "sst_core.cli.transfer", str(tmp_path / "x.ply"),
         str(tiny_example.seq), "-o", str(tmp_path / "o")],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 2 and "Traceback" not in proc.stderr


def test_the_console_script_exits_at_once_with_everything_written(
    tiny_example, tiny_checkpoint, tmp_path
):
    """It skips the interpreter's teardown (os._exit): the outputs and messages are whole."""
    out = tmp_path / "o"
    proc = subprocess.run(
        [sys.executable, "-m", "sst_core.cli.transfer", str(tiny_example.identity),
         str(tiny_example.seq), "-o", str(out), "--checkpoint", str(tiny_checkpoint)],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    seq = read_sequence(tiny_example.seq)
    assert sorted(p.name for p in out.iterdir()) == [p.name for p in seq.paths]
    expected = transfer(load_checkpoint(tiny_checkpoint), read_mesh(tiny_example.identity).vertices,
                        seq.vertices)  # fmt: skip
    written = [trimesh.load(out / p.name, process=False).vertices for p in seq.paths]
    np.testing.assert_allclose(np.stack(written), expected, atol=1e-4)
    assert "sst-transfer" in proc.stderr  # the progress bar, flushed before the exit


def test_y_up_inputs_give_y_up_outputs(tiny_example, tiny_checkpoint, tmp_path, capsys):
    """With --y-up, outputs come back in the user's own frame, equal to the Z-up run turned."""
    y_ident, y_seq = y_up_copy(tmp_path, tiny_example)
    ckpt = ("--checkpoint", tiny_checkpoint)
    assert run(capsys, tiny_example.identity, tiny_example.seq, "-o", tmp_path / "z", *ckpt)[0] == 0
    assert run(capsys, y_ident, y_seq, "-o", tmp_path / "y", "--y-up", *ckpt)[0] == 0
    names = sorted(p.name for p in y_seq.iterdir())
    z_out = np.stack([trimesh.load(tmp_path / "z" / n, process=False).vertices for n in names])
    y_out = np.stack([trimesh.load(tmp_path / "y" / n, process=False).vertices for n in names])
    np.testing.assert_allclose(y_out, z_up_to_y_up(z_out), atol=1e-5)


def y_up_copy(tmp_path, tiny_example) -> tuple:
    """The tiny example written Y up: ``(identity file, frames folder)``."""
    seq = read_sequence(tiny_example.seq)
    ident = read_mesh(tiny_example.identity)
    y_seq = tmp_path / "y_seq"
    y_seq.mkdir()
    for path, v in zip(seq.paths, seq.vertices):
        write_mesh(y_seq / path.name, z_up_to_y_up(v), seq.faces)
    return write_mesh(tmp_path / "y_identity.ply", z_up_to_y_up(ident.vertices), ident.faces), y_seq


def test_y_up_is_decided_from_the_identity_and_said_in_one_line(
    tiny_example, tiny_checkpoint, tmp_path, capsys
):
    y_ident, y_seq = y_up_copy(tmp_path, tiny_example)
    ckpt = ("--checkpoint", tiny_checkpoint)
    assert run(capsys, y_ident, y_seq, "-o", tmp_path / "given", "--y-up", *ckpt)[0] == 0
    status, err = run(capsys, y_ident, y_seq, "-o", tmp_path / "auto", *ckpt)
    assert status == 0, err
    notes = [line for line in on_screen(err) if "Y up" in line]
    assert len(notes) == 1 and "y_identity.ply" in notes[0] and "--z-up" in notes[0]
    for f in (tmp_path / "given").iterdir():
        assert f.read_bytes() == (tmp_path / "auto" / f.name).read_bytes()
    status, err = run(capsys, tiny_example.identity, tiny_example.seq, "-o", tmp_path / "z", *ckpt)
    assert status == 0 and "Y up" not in err  # automatic Z says nothing


def test_a_crouching_frame_is_accepted(tiny_example, tiny_checkpoint, tmp_path, capsys):
    seq = tmp_path / "seq"
    shutil.copytree(tiny_example.seq, seq)
    frame = sorted(seq.iterdir())[2]
    mesh = read_mesh(frame)
    write_mesh(frame, mesh.vertices * np.float32([1.0, 2.0, 0.55]), mesh.faces, force=True)
    status, err = run(capsys, tiny_example.identity, seq, "-o", tmp_path / "o",
                      "--checkpoint", tiny_checkpoint)  # fmt: skip
    assert status == 0, err
    assert len(list((tmp_path / "o").iterdir())) == len(list(seq.iterdir()))


def test_an_ambiguous_set_exits_2_and_writes_nothing(
    tiny_example, tiny_checkpoint, tmp_path, capsys
):
    def squashed(v):  # as deep as tall: no mesh of the set tells which way is up
        extent = v.max(0) - v.min(0)
        return v * np.float32([1.0, 0.8 / extent[1], 0.8 / extent[2]])

    seq = tmp_path / "seq"
    seq.mkdir()
    for path in sorted(tiny_example.seq.iterdir()):
        mesh = read_mesh(path)
        write_mesh(seq / path.name, squashed(mesh.vertices), mesh.faces)
    ident = read_mesh(tiny_example.identity)
    identity = write_mesh(tmp_path / "crouched.ply", squashed(ident.vertices), ident.faces)
    out = tmp_path / "o"
    status, err = run(capsys, identity, seq, "-o", out, "--checkpoint", tiny_checkpoint)
    shown = on_screen(err)
    assert status == 2 and len(shown) == 1 and "--y-up or --z-up" in shown[0], err
    assert not out.exists()
    status, err = run(capsys, identity, seq, "-o", out, "--checkpoint", tiny_checkpoint,
                      "--z-up")  # fmt: skip
    assert status == 0, err
    with pytest.raises(SystemExit) as e:
        main([str(identity), str(seq), "-o", str(tmp_path / "x"), "--y-up", "--z-up"])
    assert e.value.code == 2
