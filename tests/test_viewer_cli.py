"""``sst-view`` in-process and as a subprocess: bad input is one line and exit status 2.

The model is a real, untrained, tiny checkpoint written here (``tiny_checkpoint``); the
viewer only needs *a* model to run the pipeline end to end.
"""

import os
import subprocess
import sys

import numpy as np
import pytest
import torch

from sst_core.checkpoint import save_checkpoint
from sst_core.demo import export_example
from sst_core.model import Generator, ModelConfig
from sst_viewer.cli import main

SIZE = ["--size", "384x128"]


def _checkpoint(path, n_vertices):
    torch.manual_seed(0)
    config = ModelConfig(encoder=(8, 16, 32), decoder=(32, 16, 8), output_scale=0.05)
    save_checkpoint(path, dict(
        method="sst", model_config=config.to_dict(), train_config={},
        topology="notoes_collapse5pc", n_vertices=n_vertices, step=0, corpus={}, metrics={},
        generator=Generator(config).state_dict(),
    ))
    return path


@pytest.fixture(scope="module")
def sample(tmp_path_factory):
    return export_example(
        tmp_path_factory.mktemp("cli") / "walk", "train_03", "walk", "val_heavy",
        topology="notoes_collapse5pc", frames=6,
    )


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory):
    return _checkpoint(tmp_path_factory.mktemp("ckpt") / "tiny.pt", 615)


@pytest.fixture
def base(sample, tiny_checkpoint, tmp_path):
    return [str(sample.identity), str(sample.seq), "--checkpoint", str(tiny_checkpoint),
            "--cache-dir", str(tmp_path / "cache"), *SIZE]


def _error(capsys, argv):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("sst-view: error: "), err
    return err[0]


def test_missing_identity(capsys, base, tmp_path):
    argv = [str(tmp_path / "nope.ply"), *base[1:], "--offscreen", "--out", str(tmp_path / "f.png")]
    assert "nope.ply" in _error(capsys, argv)


def test_missing_sequence_folder(capsys, base, tmp_path):
    argv = [base[0], str(tmp_path / "noseq"), *base[2:], "--offscreen", "--out",
            str(tmp_path / "f.png")]
    assert "noseq" in _error(capsys, argv)


def test_ground_truth_frame_count_mismatch(capsys, base, sample, tmp_path):
    short = tmp_path / "gt3"
    short.mkdir()
    for p in sorted(sample.gt.iterdir())[:3]:
        (short / p.name).write_bytes(p.read_bytes())
    argv = [*base, "--gt", str(short), "--offscreen", "--out", str(tmp_path / "f.png")]
    assert "has 3 frames" in _error(capsys, argv)


def test_output_folder_with_other_vertex_count(capsys, base, tmp_path, sample):
    other = tmp_path / "other"
    other.mkdir()
    from sst_core.io import read_mesh, write_mesh

    for p in sorted(sample.seq.iterdir()):
        mesh = read_mesh(p)
        write_mesh(other / p.name, mesh.vertices[:-5], mesh.faces[mesh.faces.max(1) < 610])
    argv = [*base, "--output", f"bad={other}", "--out", str(tmp_path / "f.png")]
    assert "615" in _error(capsys, argv)


def test_bad_method_argument(capsys, base, tmp_path):
    assert "NAME=PATH" in _error(capsys, [*base, "--method", "nopath", "--out",
                                          str(tmp_path / "f.png")])


def test_two_methods_figure_with_timeline(base, sample, tmp_path):
    fig = tmp_path / "two.png"
    argv = [*base[:-2], "--gt", str(sample.gt), "--output", f"copy={sample.seq}", "--out",
            str(fig), "--frames", "0,3", "--timeline", "--size", "500x420"]
    assert main(argv) == 0
    import imageio.v3 as iio

    image = iio.imread(fig)
    assert image.shape[1] == 500 and image.shape[0] > 420  # two rows of frames, one timeline


def test_offscreen_flag_forces_egl_even_with_a_display(monkeypatch):
    from sst_viewer import backend

    monkeypatch.setenv("DISPLAY", ":99")
    monkeypatch.setattr(backend, "display_answers", lambda: True)
    monkeypatch.delenv("VTK_DEFAULT_OPENGL_WINDOW", raising=False)
    backend.prepare(off_screen=True)
    assert "VTK_DEFAULT_OPENGL_WINDOW" not in os.environ
    backend.prepare(off_screen=True, force=True)
    assert os.environ["VTK_DEFAULT_OPENGL_WINDOW"] == "vtkEGLRenderWindow"


def test_display_that_does_not_answer(capsys, base, monkeypatch, tmp_path):
    # a DISPLAY whose X server is gone: VTK alone only warns and returns 0 with no window
    from sst_viewer import backend

    monkeypatch.setenv("DISPLAY", ":987")
    monkeypatch.delenv("VTK_DEFAULT_OPENGL_WINDOW", raising=False)
    assert not backend.display_answers()
    message = _error(capsys, base)
    assert "':987'" in message and "--offscreen" in message
    # off-screen work goes on through EGL
    figure = tmp_path / "f.png"
    assert main([*base, "--out", str(figure), "--frames", "0"]) == 0
    assert figure.stat().st_size > 0
    assert os.environ["VTK_DEFAULT_OPENGL_WINDOW"] == "vtkEGLRenderWindow"


def test_display_that_refuses_the_window(capsys, base, monkeypatch):
    # the probe answered, but VTK's own connection is refused (an X server resetting as
    # its last client left): VTK falls back to EGL and returns at once, shown nothing
    from sst_viewer import backend

    monkeypatch.setenv("DISPLAY", ":987")
    monkeypatch.delenv("VTK_DEFAULT_OPENGL_WINDOW", raising=False)
    monkeypatch.setattr(backend, "display_answers", lambda: True)
    message = _error(capsys, base)
    assert "':987' refused the window" in message and "--offscreen" in message


def test_bad_checkpoint(capsys, base, tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    argv = [*base, "--checkpoint", str(bad), "--offscreen", "--out", str(tmp_path / "f.png")]
    assert "bad.pt" in _error(capsys, argv)


def test_existing_output_needs_force(capsys, base, tmp_path):
    out = tmp_path / "f.png"
    out.write_bytes(b"keep")
    assert "--force" in _error(capsys, [*base, "--offscreen", "--out", str(out)])
    assert out.read_bytes() == b"keep"
    assert not (tmp_path / "cache").exists()  # refused before the model ran


def test_bad_frames_and_suffix(capsys, base, tmp_path):
    out = str(tmp_path / "f.png")
    assert "--frames" in _error(capsys, [*base, "--offscreen", "--out", out, "--frames", "0,99"])
    assert "unsupported" in _error(capsys, [*base, "--offscreen", "--video", out])


def test_no_display_for_a_window(capsys, base, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert "--offscreen" in _error(capsys, base)


@pytest.mark.parametrize("extra", [["--offscreen"], [], ["--demo", "x.ply"], ["--clim", "0"]])
def test_usage_errors_exit_2(sample, extra):
    argv = extra if extra[:1] in (["--demo"], []) else [str(sample.identity), str(sample.seq),
                                                         *extra]
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2


def test_offscreen_figure_and_video_then_cache(base, tmp_path, sample):
    fig, video = tmp_path / "fig.png", tmp_path / "play.gif"
    argv = [*base, "--gt", str(sample.gt), "--offscreen", "--out", str(fig), "--frames", "0,5",
            "--video", str(video)]
    assert main(argv) == 0
    assert fig.stat().st_size > 0 and video.stat().st_size > 0
    assert main([*argv, "--force"]) == 0
    # one cache entry per frame (the video drew all 6), reused by the second run
    assert len(list((tmp_path / "cache").glob("transfer-*/*.npy"))) == 6


def test_subprocess_bad_input(tmp_path):
    code = "from sst_viewer.cli import console; console()"  # the console script
    run = subprocess.run(
        [sys.executable, "-c", code, str(tmp_path / "missing.ply"), str(tmp_path), "--offscreen",
         "--out", str(tmp_path / "f.png")],
        capture_output=True, text=True, timeout=120,
    )
    assert run.returncode == 2
    lines = [ln for ln in run.stderr.splitlines() if ln.startswith("sst-view")]
    assert lines and lines[-1].startswith("sst-view: error: ") and "missing.ply" in lines[-1]
    assert "Traceback" not in run.stderr


def test_the_console_script_writes_a_whole_figure_and_video(base, tmp_path):
    """It exits without the interpreter's teardown (os._exit) once they are written."""
    import imageio.v3 as iio

    fig, video = tmp_path / "f.png", tmp_path / "v.mp4"
    run = subprocess.run(
        [sys.executable, "-c", "from sst_viewer.cli import console; console()", *base,
         "--offscreen", "--out", str(fig), "--frames", "0", "--video", str(video)],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr[-2000:]
    height, width = iio.imread(fig).shape[:2]  # a whole PNG
    assert f"wrote {fig} ({width}x{height})" in run.stderr  # flushed before the exit
    assert len(iio.imread(video)) == 6  # every frame encoded, the file closed


@pytest.fixture(scope="module")
def y_up_sample(sample, tmp_path_factory):
    """The sample written Y up: identity, seq/ and gt/ turned as a Y-up tool writes them."""
    from types import SimpleNamespace

    from sst_core.io import read_mesh, read_sequence, write_mesh, write_sequence, z_up_to_y_up

    out = tmp_path_factory.mktemp("y_up")
    ident = read_mesh(sample.identity)
    folders = {}
    for name in ("seq", "gt"):
        seq = read_sequence(getattr(sample, name))
        names = [p.name for p in seq.paths]
        write_sequence(out / name, z_up_to_y_up(seq.vertices), seq.faces, names)
        folders[name] = out / name
    identity = write_mesh(out / "identity.ply", z_up_to_y_up(ident.vertices), ident.faces)
    return SimpleNamespace(identity=identity, **folders)


def test_y_up_input_is_shown_upright_off_screen(y_up_sample, sample, tiny_checkpoint, tmp_path,
                                                capsys):
    from sst_core.io import read_mesh, read_sequence
    from sst_viewer.app import load_data

    fig = tmp_path / "fig.png"
    argv = [str(y_up_sample.identity), str(y_up_sample.seq), "--gt", str(y_up_sample.gt),
            "--checkpoint", str(tiny_checkpoint), "--cache-dir", str(tmp_path / "cache"), *SIZE,
            "--offscreen", "--out", str(fig), "--frames", "0"]
    assert main([*argv, "--y-up"]) == 0
    assert fig.stat().st_size > 0
    assert "Y up" not in capsys.readouterr().err  # given, not decided: nothing to say
    assert main([*argv, "--force"]) == 0  # decided from the standing identity, said once
    notes = [line for line in capsys.readouterr().err.splitlines() if "Y up" in line]
    assert len(notes) == 1 and notes[0].startswith("sst-view: ") and "--z-up" in notes[0]
    # what the panels show is the Z-up body, upright; an --output folder is turned too
    from sst_viewer.methods import MethodSpec

    data = load_data(y_up_sample.identity, y_up_sample.seq, y_up_sample.gt, up="y",
                     methods=[MethodSpec("copy", folder=y_up_sample.seq)])
    z_seq = read_sequence(sample.seq).vertices
    assert data.inputs.up.axis == "y"
    np.testing.assert_allclose(data.inputs.identity, read_mesh(sample.identity).vertices,
                               atol=1e-6)
    np.testing.assert_allclose(data.inputs.poses.take([0, 5]), z_seq[[0, 5]], atol=1e-6)
    np.testing.assert_allclose(data.inputs.gt.get(2), read_sequence(sample.gt).vertices[2],
                               atol=1e-6)
    np.testing.assert_allclose(data.methods[0].verts.get(1), z_seq[1], atol=1e-6)


def test_up_options_are_for_files(capsys, base):
    with pytest.raises(SystemExit) as e:
        main([*base, "--y-up", "--z-up"])
    assert e.value.code == 2
    with pytest.raises(SystemExit) as e:
        main(["--demo", "--y-up"])
    assert e.value.code == 2
