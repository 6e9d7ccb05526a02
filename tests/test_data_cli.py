"""`python -m dflow.data`: synth, stats, preview and dump."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from dflow.data.folder import SPLFolder
from tests.conftest import run_module
from tests.test_data import folder_digest, write_sequence


def make_root(tmp_path):
    root = tmp_path / "spl"
    for k in range(5):
        write_sequence(root, f"seq_{k}", n_frames=6)
    (root / "splits.yaml").write_text("train: [seq_0, seq_1, seq_2]\nval: [seq_3]\ntest: [seq_4]\n")
    return root


def data_args(root, *extra):
    return [
        *("data=spl", f"data.root={root}", "data.width=32", "data.height=24", "data.clip_len=2"),
        *("data.train_clip_len=null", "data.clip_stride=1", *extra),  # training clips as long as the windows
    ]


def last_json(result):
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    return json.loads(result.stdout.strip().splitlines()[-1])


def test_stats_counts_by_hand(tmp_path):
    root = make_root(tmp_path)
    for k in range(5):  # exact labels 4 columns wider than the labels (2 at the network's 32 px)
        (root / f"seq_{k}" / "exact").mkdir()
        for i in range(6):
            exact = np.zeros((48, 64), np.uint8)
            exact[:, : 4 * (i + 1) + 4] = 255
            cv2.imwrite(str(root / f"seq_{k}" / "exact" / f"{i:05d}.png"), exact)
    ran = run_module("dflow.data", "stats", *data_args(root, "data.train_clip_len=3"), cwd=tmp_path)
    stats = last_json(ran)
    train = stats["splits"]["train"]
    # 3-frame training clips ending at frames 2..5 of each 6-frame sequence; 2-frame val windows at 1, 3, 5
    assert train["sequences"] == ["seq_0", "seq_1", "seq_2"] and train["frames"] == 18 and train["clips"] == 12
    assert stats["splits"]["val"]["clips"] == 3
    # frame i's label covers columns < 4 (i + 1) of 64: mean over i = 0..5 is 4 * 3.5 / 64
    assert abs(stats["splits"]["test"]["label_coverage_mean"] - 14 / 64) < 1e-3
    assert stats["splits"]["val"]["loader_frames_per_s"] > 0
    # at 32 px, label columns < 2 (i + 1), exact < 2 (i + 1) + 2: Dice 2 * 42 / (42 + 54), and the
    # outlines (the last column in each) 2 px apart in every row
    assert stats["splits"]["test"]["labels"] == {"dice_vs_exact": 0.875, "boundary_px_vs_exact": 2.0}
    assert "labels against exact: Dice 0.875, outlines 2.00 px apart" in ran.stdout


def test_dump_writes_what_the_loader_feeds(tmp_path):
    root = make_root(tmp_path)
    before = folder_digest(root)
    out = tmp_path / "dump"
    ran = run_module("dflow.data", "dump", "--out", str(out), "--split", "test", *data_args(root), cwd=tmp_path)
    result = last_json(ran)
    assert result["frames"] == 6 and result["sequences"] == ["seq_4"]
    assert "dump test: 6/6 frames (seq_4)" in ran.stderr  # its progress, as a log shows it
    loaded = SPLFolder(root, split="test", clip_len=1, width=32, height=24)
    for i in range(6):
        frame = cv2.cvtColor(cv2.imread(str(out / "seq_4" / "frames" / f"{i:06d}.png")), cv2.COLOR_BGR2RGB)
        label = cv2.imread(str(out / "seq_4" / "labels" / f"{i:06d}.png"), cv2.IMREAD_GRAYSCALE)
        np.testing.assert_array_equal(frame, loaded.sequences[0].frames[i])
        np.testing.assert_array_equal(label > 0, loaded.sequences[0].masks[i])
        assert set(np.unique(label)) <= {0, 255}
    assert folder_digest(root) == before
    again = run_module("dflow.data", "dump", "--out", str(out), *data_args(root), cwd=tmp_path)
    assert again.returncode == 2 and "not empty" in again.stderr
    (tmp_path / "afile").write_text("")
    on_file = run_module("dflow.data", "dump", "--out", str(tmp_path / "afile"), *data_args(root), cwd=tmp_path)
    assert on_file.returncode == 2 and "cannot write into" in on_file.stderr and "Traceback" not in on_file.stderr


def test_dump_that_cannot_write_a_frame_says_so_and_leaves_out_empty(tmp_path, monkeypatch, capsys):
    """An image OpenCV fails to write part-way (a full disk) is one line, and the frames before it are not kept."""
    from dflow.data.__main__ import main

    real = cv2.imwrite
    monkeypatch.setattr(cv2, "imwrite", lambda path, *a: not path.endswith("000003.png") and real(path, *a))
    out = tmp_path / "dump"
    with pytest.raises(SystemExit) as stopped:
        main(["dump", "--out", str(out), "--split", "test", *data_args(make_root(tmp_path))])
    assert stopped.value.code == 2 and "could not write" in capsys.readouterr().err
    assert list(out.iterdir()) == [] and not (tmp_path / "dump.partial").exists()


def test_preview_png(tmp_path):
    root = make_root(tmp_path)
    out = tmp_path / "preview.png"
    result = last_json(
        run_module(
            "dflow.data", "preview", "--out", str(out), "--count", "6", "--columns", "3", *data_args(root), cwd=tmp_path
        )
    )
    sheet = cv2.imread(str(out))
    assert result["frames"] == 6 and sheet.shape == (2 * (24 + 14), 3 * 32, 3)


def test_preview_shows_each_frame_once(tmp_path, capsys):
    """More frames asked than the split has labelled (6, in seq_3): each is shown once, not repeated."""
    from dflow.data.__main__ import main

    out = tmp_path / "val.png"
    args = ["preview", "--split", "val", "--out", str(out), "--count", "24", "--columns", "6"]
    assert main([*args, *data_args(make_root(tmp_path))]) == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["frames"] == 6
    assert cv2.imread(str(out)).shape == (24 + 14, 6 * 32, 3)


def test_synth_into_a_folder(tmp_path):
    out = tmp_path / "synthetic"
    result = last_json(run_module("dflow.data", "synth", "--out", str(out), "debug=smoke", cwd=tmp_path))
    assert result["root"] == str(out) and (out / "dflow_synthetic.json").is_file()
    assert len(SPLFolder(out, split="train", clip_len=2, width=16, height=12)) > 0


def test_errors_are_one_line(tmp_path, monkeypatch, capsys):
    """A bad value and an unknown data set, through the command's main in this process."""
    from dflow.data.__main__ import main

    monkeypatch.chdir(tmp_path)
    for argv, says in (
        (["stats", "data=spl", "data.root=null", "data.synthetic.seed=-1"], "data.synthetic.seed"),
        (["stats", "data=nope"], "data"),
    ):
        with pytest.raises(SystemExit) as stopped:
            main(argv)
        err = capsys.readouterr().err
        assert stopped.value.code == 2 and "Traceback" not in err, err
        (line,) = err.strip().splitlines()
        assert line.startswith("dflow.data stats: ") and says in line, line


def test_dump_of_an_smd_folder_matches_the_horizon_lines(tmp_path):
    """The masks `dump` writes for an SMD-format folder are the sea below each frame's HorizonGT line,
    evaluated here per pixel centre from the .mat file with scipy alone."""
    import scipy.io

    from dflow.data.synthetic.smd import generate_synthetic_smd

    root = generate_synthetic_smd(tmp_path / "smd", num_videos=3, frames_per_video=6, width=96, height=54, seed=1)
    out = tmp_path / "dump"
    args = ["data=smd", f"data.root={root}", "data.width=48", "data.height=36", "data.clip_len=2"]
    (videos_dir := root / "VIS_Onboard").joinpath("splits.yaml").write_text(
        "train: [MVI_0788_VIS_OB]\nval: [MVI_0789_VIS_OB]\ntest: [MVI_0790_VIS_OB]\n"
    )
    result = last_json(run_module("dflow.data", "dump", "--out", str(out), "--split", "test", *args, cwd=tmp_path))
    assert result["sequences"] == ["MVI_0790_VIS_OB"] and result["frames"] == 6
    (mat,) = (videos_dir / "HorizonGT").glob("MVI_0790_VIS_OB*HorizonGT.mat")
    entries = scipy.io.loadmat(mat)["structXML"][0]
    sx, sy = 48 / 96, 36 / 54
    ys, xs = np.mgrid[0:36, 0:48] + 0.5  # pixel centres of the resized frame
    x_src, y_src = xs / sx + 0.5, ys / sy + 0.5  # back to 1-based source pixel coordinates
    for i, entry in enumerate(entries):
        X, Y, Nx, Ny = (float(np.squeeze(entry[f])) for f in ("X", "Y", "Nx", "Ny"))
        offset = Nx * (x_src - X) + Ny * (y_src - Y)  # signed distance along the normal
        below = offset * np.sign(Ny) > 0  # the side of larger y is the sea
        mask = cv2.imread(str(out / "MVI_0790_VIS_OB" / "labels" / f"{i:06d}.png"), cv2.IMREAD_GRAYSCALE) > 0
        near_line = np.abs(offset) / np.hypot(Nx, Ny) < 1.5 / min(sx, sy)
        assert (mask != below)[~near_line].sum() == 0
        assert 0.2 < mask.mean() < 0.9


def test_preview_into_a_folder_behind_a_file_says_so_in_one_line(tmp_path, capsys):
    from dflow.data.__main__ import main

    (tmp_path / "file").write_text("x")
    with pytest.raises(SystemExit) as stopped:
        main(["preview", "--out", str(tmp_path / "file" / "p.png"), *data_args(make_root(tmp_path))])
    err = capsys.readouterr().err  # the data's own warnings come before it
    line = err.strip().splitlines()[-1]
    assert stopped.value.code == 2 and "Traceback" not in err and (tmp_path / "file").read_text() == "x"
    assert line.startswith(f"dflow.data preview: cannot write into {tmp_path / 'file'} (") and "another --out" in line


def test_preview_refuses_its_out_before_it_loads_the_data(tmp_path, capsys):
    """An explicit --out behind a file is refused first: the data set (here with no root at all) is
    never loaded, so its line is the --out's, not the data's."""
    from dflow.data.__main__ import main

    (tmp_path / "file").write_text("x")
    with pytest.raises(SystemExit) as stopped:
        main(["preview", "--out", str(tmp_path / "file" / "p.png"), *data_args(tmp_path / "no_such_root")])
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert stopped.value.code == 2 and line.startswith(f"dflow.data preview: cannot write into {tmp_path / 'file'} (")


def test_an_empty_root_is_refused_as_the_training_check_refuses_it(tmp_path, monkeypatch, capsys):
    """`data.root=` (an unset $DATA, say) is refused by training's config check; `data stats` took the
    synthetic set instead. Both now say the config check's line."""
    from dflow.config import plain
    from dflow.config.overrides import compose_or_explain
    from dflow.data.__main__ import main
    from dflow.errors import ConfigError
    from dflow.training.validate import check_data

    monkeypatch.chdir(tmp_path)
    with pytest.raises(ConfigError) as refused:
        check_data(plain(compose_or_explain("train", ["data=spl", "data.root="]).data))
    with pytest.raises(SystemExit) as stopped:
        main(["stats", "data=spl", "data.root="])
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert stopped.value.code == 2 and line == f"dflow.data stats: {refused.value}"
    assert not (tmp_path / "cache").exists()
