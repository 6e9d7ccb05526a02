"""`python -m dflow.eval` and `python -m dflow.report` end to end on smoke-sized runs: the files
they write, a handcrafted method's Dice against a direct OpenCV computation, and the colour
ablation sweep with its learning-curve figure."""

from __future__ import annotations

import csv
import json
import logging

import cv2
import numpy as np
import pytest
import yaml

from dflow.config import plain
from dflow.data.datamodule import SegmentationDataModule
from dflow.eval import EvalError, entries
from tests.conftest import paths_under, run_module

HANDCRAFTED = ["adaptive_mean", "adaptive_gaussian", "distance_transform"]


def last_json(result) -> dict:
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    return json.loads(result.stdout.strip().splitlines()[-1])


# what these sweeps' tests read (labels, configs, metrics and curves per epoch) needs no more
LIMITS = ("+trainer.limit_train_batches=2", "+trainer.limit_val_batches=2", "callbacks.profiler=null")


def sweep_in(base, sweep, *overrides: str):
    """`python -m dflow.train -m overrides...` into `sweep`, on the tiny synthetic sets, paths under base."""
    result = run_module(
        "dflow.train", "-m", "debug=smoke", *overrides, f"hydra.sweep.dir={sweep}", *paths_under(base), cwd=base
    )
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]


@pytest.fixture(scope="module")
def table_sweep(tmp_path_factory):
    """Two of the SPL table's recipes trained for two epochs on the tiny synthetic set."""
    base = tmp_path_factory.mktemp("table")
    sweep = base / "sweep"
    sweep_in(base, sweep, "experiment=spl_dflow_small_bce,spl_fastscnn", "trainer.max_epochs=2", *LIMITS)
    return base, sweep


@pytest.fixture(scope="module")
def table_eval(table_sweep):
    base, sweep = table_sweep
    out = base / "eval"
    result = run_module(
        "dflow.eval",
        f"runs={sweep}",
        f"models=[{','.join(HANDCRAFTED)}]",
        "debug=smoke",
        "figure_frames=3",
        f"hydra.run.dir={out}",
        *paths_under(base),
        cwd=base,
    )
    return base, out, last_json(result)


def test_eval_scores_every_method_on_one_split(table_eval):
    _, out, printed = table_eval
    written = json.loads((out / "metrics.json").read_text())
    assert written == printed
    assert list(written["models"]) == ["D-Flow_small", "Fast-SCNN", *HANDCRAFTED]
    for label, scores in written["models"].items():
        for key in ("dice", "iou", "dice_exact", "temporal_agreement", "ms_per_frame", "params", "dice_stream"):
            assert key in scores, (label, key)
        assert 0 <= scores["dice_stream_last"] <= 1 and 0 <= scores["iou_stream"] <= scores["dice_stream"]
        assert 0 <= scores["dice"] <= 1 and 0 <= scores["iou"] <= scores["dice"]
    assert written["models"]["D-Flow_small"]["params"] > 0 == written["models"]["adaptive_mean"]["params"]
    # every model saw the same frames: the labels' own agreement is one number
    assert len({s["label_temporal_agreement"] for s in written["models"].values()}) == 1


def test_eval_writes_the_table_and_the_figure(table_eval):
    _, out, printed = table_eval
    table = (out / "results.md").read_text()
    for label in printed["models"]:
        assert f"| {label} |" in table
    figure = cv2.imread(str(out / "qualitative.png"))
    height, width = printed["data"]["height"], printed["data"]["width"]
    scale = -(-160 // width)  # small frames are enlarged so the column titles fit
    columns = 2 + len(printed["models"])  # the frame, its label, one per model
    assert figure.shape[1] == columns * width * scale + (columns - 1) * 2
    assert figure.shape[0] > 3 * height * scale  # three rows of frames under a title bar


def written_rows(out, name: str) -> list[dict]:
    with (out / name).open() as handle:
        return list(csv.DictReader(handle))


def smoke_test_sequences(base, compose_config):
    """The test split's decoded sequences of the tiny synthetic set dflow.eval scored."""
    cfg = compose_config(["debug=smoke", *paths_under(base)], config_name="eval", return_hydra_config=False)
    return SegmentationDataModule(**plain(cfg.data)).dataset("test").sequences


def adaptive_gaussian_mask(frame) -> np.ndarray:
    """The adaptive_gaussian method worked out with OpenCV: luma at most 0.8 of its 51x51 Gaussian mean."""
    y = cv2.cvtColor(np.ascontiguousarray(frame), cv2.COLOR_RGB2YUV)[..., 0].astype(np.float32)
    return y <= cv2.GaussianBlur(y, (51, 51), 0, borderType=cv2.BORDER_REPLICATE) * 0.8


def test_eval_dice_of_a_handcrafted_method_equals_opencv(table_eval, compose_config):
    base, _, printed = table_eval
    cfg = compose_config(["debug=smoke", *paths_under(base)], config_name="eval", return_hydra_config=False)
    datamodule = SegmentationDataModule(**plain(cfg.data))
    test = datamodule.dataset("test")
    both = predicted = target = 0
    for i in range(len(test)):
        clip, mask = test[i][0], test[i][1]
        pred = adaptive_gaussian_mask((clip[-1].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8))
        label = mask[0].numpy() > 0.5
        both += int((pred & label).sum())
        predicted += int(pred.sum())
        target += int(label.sum())
    assert printed["models"]["adaptive_gaussian"]["dice"] == pytest.approx(2 * both / (predicted + target), abs=1e-6)


def test_eval_on_the_val_split(tmp_path):
    out = tmp_path / "eval"
    args = ["models=[adaptive_mean]", "split=val", "debug=smoke", f"hydra.run.dir={out}", *paths_under(tmp_path)]
    printed = last_json(run_module("dflow.eval", *args, cwd=tmp_path))
    assert printed["split"] == "val" and printed["models"]["adaptive_mean"]["ms_per_frame"] > 0
    assert 0 < printed["models"]["adaptive_mean"]["dice"] < 1


def test_eval_of_a_trainable_model_without_weights_says_what_to_pass(tmp_path):
    result = run_module("dflow.eval", "model=dflow_small", "debug=smoke", *paths_under(tmp_path), cwd=tmp_path)
    assert result.returncode != 0
    assert "model=dflow_small has weights to train and none are given" in result.stderr
    assert "ckpt_path=" in result.stderr and "Traceback" not in result.stderr


def test_eval_of_one_model_named_without_brackets_scores_that_model(compose_config):
    # as runs= takes one folder: models=adaptive_mean is the one-item list, not its letters
    cfg = compose_config(["models=adaptive_mean"], config_name="eval", return_hydra_config=False)
    ((label, source),) = entries(cfg)
    assert label == "adaptive_mean" and source["model"]["name"] == "adaptive_mean"


@pytest.mark.parametrize("key", ["models", "runs"])
def test_eval_of_an_empty_list_says_what_to_give(compose_config, key):
    # models=[] fell back to the config's model and, after loading the data, said it had weights to train
    cfg = compose_config([f"{key}=[]"], config_name="eval", return_hydra_config=False)
    with pytest.raises(EvalError, match=rf"^{key}=\[\] names nothing to evaluate; list one or more in it"):
        entries(cfg)


def test_eval_refused_by_the_config_check_leaves_no_run_folder(tmp_path):
    result = run_module("dflow.eval", "models=[adaptive_mean]", "split=tset", *paths_under(tmp_path), cwd=tmp_path)
    assert result.returncode == 2 and "Traceback" not in result.stderr, result.stderr[-2000:]
    assert result.stderr.strip().splitlines()[-1].startswith("dflow.eval: split"), result.stderr[-2000:]
    assert not (tmp_path / "logs").exists()


def test_eval_of_a_missing_checkpoint_names_it(tmp_path):
    result = run_module("dflow.eval", f"ckpt_path={tmp_path / 'nope.ckpt'}", "debug=smoke", cwd=tmp_path)
    assert result.returncode != 0 and f"ckpt_path={tmp_path / 'nope.ckpt'} does not exist" in result.stderr


def test_report_gathers_the_sweep(table_sweep):
    base, sweep = table_sweep
    printed = last_json(run_module("dflow.report", str(sweep), "--out", str(base / "report"), cwd=base))
    rows = list(csv.DictReader((base / "report" / "report.csv").open()))
    assert [r["label"] for r in rows] == ["D-Flow_small", "Fast-SCNN"] == [r["label"] for r in printed["rows"]]
    for row in rows:
        assert row["epochs"] == "2" and 0 <= float(row["test_dice"]) <= 1
        metrics = json.loads((sweep / row["run"].split("/")[-1] / "metrics.json").read_text())
        assert float(row["test_dice"]) == pytest.approx(metrics["test/dice"])
        assert float(row["test_dice_stream"]) == pytest.approx(metrics["test/dice_stream"])
        assert float(row["best_val_dice_stream"]) == pytest.approx(metrics["best_val_dice_stream"])
    assert "| D-Flow_small |" in (base / "report" / "report.md").read_text()
    history = list(csv.DictReader((sweep / "0" / "history.csv").open()))
    drawn = printed["curves"]["D-Flow_small"]  # the Dice axis draws each epoch's val Dice
    assert [v for _, v in drawn["val/dice_stream"]] == pytest.approx([float(r["val/dice_stream"]) for r in history])
    assert [e for e, _ in drawn["val/dice"]] == [1, 2] and "train/loss" in drawn
    curves = cv2.imread(str(base / "report" / "learning_curves.png"))
    assert curves is not None and curves.shape[1] > curves.shape[0]  # two panels side by side


def test_history_has_one_row_per_epoch(table_sweep):
    _, sweep = table_sweep
    rows = list(csv.DictReader((sweep / "0" / "history.csv").open()))
    assert [int(r["epoch"]) for r in rows] == [0, 1]
    assert all(float(r["train/loss"]) > 0 and float(r["val/loss"]) > 0 for r in rows)
    # the learning rate of each epoch: Adam's 3e-3 annealed by a cosine over the 2 epochs, by hand
    assert [float(r["train/lr"]) for r in rows] == pytest.approx([3e-3, 3e-3 * (1 + np.cos(np.pi / 2)) / 2])
    assert float(rows[1]["elapsed_s"]) > float(rows[0]["elapsed_s"])


def test_the_learning_rate_of_every_step_goes_to_tensorboard(table_sweep):
    """The default callbacks' learning-rate monitor: one lr-Adam point per optimiser step, the
    epoch's cosine value (the schedule steps per epoch), read back from the event file."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    _, sweep = table_sweep
    points = []
    for events in sorted((sweep / "0" / "tensorboard").rglob("events.out.tfevents.*")):
        accumulator = EventAccumulator(str(events))
        accumulator.Reload()
        if "lr-Adam" in accumulator.Tags()["scalars"]:
            points += accumulator.Scalars("lr-Adam")
    steps_per_epoch = len(points) // 2
    assert len(points) == 2 * steps_per_epoch > 0 and [p.step for p in points] == list(range(len(points)))
    assert [p.value for p in points] == pytest.approx([3e-3] * steps_per_epoch + [1.5e-3] * steps_per_epoch)


def test_report_of_a_folder_without_runs_says_so(tmp_path):
    result = run_module("dflow.report", str(tmp_path), cwd=tmp_path)
    assert result.returncode != 0 and "holds no dflow.train run" in result.stderr


def test_colour_ablation_sweep_and_its_learning_curves(tmp_path, compose_config):
    """experiment=smd_colour_ablation sweeps the paper's seven colour settings (its config says
    which); two of them, a single flow and the Y-only double flow, trained for one tiny epoch: each
    run is labelled by its colour setting, its model takes that setting's colours, and the report
    draws a learning-curve panel per run."""
    swept = compose_config(["experiment=smd_colour_ablation"]).hydra.sweeper.params.colour
    assert swept.split(",") == ["rgb", "hsv", "yuv", "rgb_yuv", "rgb_hsv", "hsv_yuv", "rgb_y"]
    sweep = tmp_path / "ablation"
    tiny = ("trainer.max_epochs=1", "+trainer.limit_train_batches=1", "+trainer.limit_val_batches=1")
    # colour= on the command line replaces the experiment's own list of values
    sweep_in(
        tmp_path,
        sweep,
        "experiment=smd_colour_ablation",
        "colour=hsv,rgb_y",
        "model.hidden_channels=[4,4]",
        *tiny,
        "test=false",
        "callbacks.profiler=null",
    )
    printed = last_json(run_module("dflow.report", str(sweep), cwd=tmp_path))
    labels = [r["label"] for r in printed["rows"]]
    assert sorted(labels) == ["hsv", "rgb_y"]
    colours = {}
    for run in sweep.iterdir():
        if (run / ".hydra").is_dir():
            config = yaml.safe_load((run / ".hydra" / "config.yaml").read_text())
            colours[json.loads((run / "metrics.json").read_text())["label"]] = config["model"]["colours"]
    assert colours == {"rgb_y": ["rgb", "y"], "hsv": ["hsv"]}
    assert set(printed["curves"]) == {"hsv", "rgb_y"} and all("val/dice" in c for c in printed["curves"].values())
    curves = cv2.imread(str(sweep / "learning_curves.png"))
    assert curves is not None and curves.shape[1] > curves.shape[0]  # two panels side by side


def test_eval_writes_the_drift_curves_by_frame_index(table_eval, compose_config):
    """stream_drift.csv: per model and frame index, Dice over the sequences that reach it (checked
    at frame 0 against OpenCV for a handcrafted method), how many do, and the state's RMS (none
    for a method without a state); stream_drift.png draws them."""
    base, out, printed = table_eval
    rows = written_rows(out, "stream_drift.csv")
    assert {r["model"] for r in rows} == set(printed["models"])
    sequences = smoke_test_sequences(base, compose_config)
    lengths = [len(s.frames) for s in sequences]
    gaussian = [r for r in rows if r["model"] == "adaptive_gaussian"]
    assert [int(r["sequences"]) for r in gaussian] == [sum(n > t for n in lengths) for t in range(max(lengths))]
    both = predicted = target = 0
    for s in sequences:
        pred = adaptive_gaussian_mask(s.frames[0])
        label = np.asarray(s.masks[0], dtype=bool)
        both, predicted, target = both + (pred & label).sum(), predicted + pred.sum(), target + label.sum()
    assert float(gaussian[0]["dice"]) == pytest.approx(2 * both / (predicted + target), abs=1e-6)
    assert all(r["state_rms"] == "nan" for r in gaussian)  # no state to measure
    dflow_rms = [float(r["state_rms"]) for r in rows if r["model"] == "D-Flow_small"]
    assert all(v > 0 for v in dflow_rms) and len(dflow_rms) == max(lengths)
    figure = cv2.imread(str(out / "stream_drift.png"))
    assert figure is not None and figure.shape[0] > 200


def test_eval_writes_each_sequences_streaming_dice(table_eval, compose_config):
    """stream_sequences.csv: per model and sequence, Dice over all its frames, against the labels
    and the exact labels, and the field's predicted and labelled share of its pixels, checked for
    a handcrafted method against OpenCV and scikit-learn; the sequences pool to dice_stream."""
    from sklearn.metrics import f1_score

    base, out, printed = table_eval
    rows = written_rows(out, "stream_sequences.csv")
    assert {r["model"] for r in rows} == set(printed["models"])
    sequences = smoke_test_sequences(base, compose_config)
    gaussian = {r["sequence"]: r for r in rows if r["model"] == "adaptive_gaussian"}
    assert list(gaussian) == [s.name for s in sequences]
    for s in sequences:
        pred = np.stack([adaptive_gaussian_mask(frame) for frame in s.frames]).ravel()
        label = np.stack([np.asarray(m, dtype=bool) for m in s.masks]).ravel()
        exact = np.stack([np.asarray(m, dtype=bool) for m in s.exact]).ravel()
        row = gaussian[s.name]
        assert int(row["frames"]) == int(row["labelled_frames"]) == len(s.frames)  # every frame labelled
        assert float(row["dice"]) == pytest.approx(f1_score(label, pred), abs=1e-6)
        assert float(row["dice_exact"]) == pytest.approx(f1_score(exact, pred), abs=1e-6)
        assert float(row["field_predicted"]) == pytest.approx(pred.mean(), abs=1e-6)
        assert float(row["field_labelled"]) == pytest.approx(label.mean(), abs=1e-6)
    # the per-sequence counts pool to the split's figure: 2 TP / (2 TP + FP + FN) over all frames
    height, width = sequences[0].frames[0].shape[:2]
    both = total = 0.0
    for r in (r for r in rows if r["model"] == "D-Flow_small"):
        shares = (float(r["field_predicted"]) + float(r["field_labelled"])) * int(r["labelled_frames"]) * height * width
        both, total = both + float(r["dice"]) * shares, total + shares  # dice * (2 TP + FP + FN) = 2 TP
    assert both / total == pytest.approx(printed["models"]["D-Flow_small"]["dice_stream"], abs=1e-5)


def test_report_groups_seeds_of_one_recipe_into_mean_and_std(tmp_path):
    """Three runs of one recipe (seed=1,2,3 among their overrides) and one of another: the group
    has numpy's mean and sample standard deviation of each metric, n=3, and the lone run n=1."""
    from dflow.report import report

    values = {"1": 0.80, "2": 0.84, "3": 0.79}
    for i, (seed, dice) in enumerate(values.items()):
        run = tmp_path / "sweep" / str(i)
        (run / ".hydra").mkdir(parents=True)
        (run / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump(["model=dflow_small", f"seed={seed}"]))
        metrics = {"test/dice_stream": dice, "test/dice": dice - 0.01 * i, "profile/params": 44981.0}
        (run / "metrics.json").write_text(json.dumps(metrics))
    other = tmp_path / "sweep" / "3"
    (other / ".hydra").mkdir(parents=True)
    (other / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump(["model=fastscnn", "seed=1"]))
    (other / "metrics.json").write_text(json.dumps({"test/dice_stream": 0.9}))
    for seed in (4, 5):  # runs whose only override is the seed: the defaults, over seeds
        run = tmp_path / "sweep" / f"defaults{seed}"
        (run / ".hydra").mkdir(parents=True)
        (run / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump([f"seed={seed}"]))
        (run / "metrics.json").write_text(json.dumps({"test/dice_stream": 0.7 + 0.1 * (seed - 4)}))
    result = report(tmp_path / "sweep")
    groups = {g["label"]: g for g in result["groups"]}
    assert set(groups) == {"model=dflow_small", "model=fastscnn", "defaults"}
    assert groups["defaults"]["n"] == 2 and groups["defaults"]["test_dice_stream"]["mean"] == pytest.approx(0.75)
    small = groups["model=dflow_small"]
    assert small["n"] == 3 and len(small["runs"]) == 3
    stream = np.array(list(values.values()))
    window = stream - 0.01 * np.arange(3)
    assert small["test_dice_stream"]["mean"] == pytest.approx(stream.mean())
    assert small["test_dice_stream"]["std"] == pytest.approx(stream.std(ddof=1))
    assert small["test_dice"]["std"] == pytest.approx(window.std(ddof=1))
    assert small["params"] == {"mean": 44981.0, "std": 0.0, "n": 3}
    assert groups["model=fastscnn"]["n"] == 1 and groups["model=fastscnn"]["test_dice_stream"]["std"] is None
    text = (tmp_path / "sweep" / "report.md").read_text()
    assert f"| model=dflow_small | 3 | 44,981 ± 0 | {stream.mean():.3f} ± {stream.std(ddof=1):.3f} |" in text
    assert "| model=fastscnn | 1 |" not in text  # a lone run is no group to average
    saved = list(csv.DictReader((tmp_path / "sweep" / "groups.csv").open()))
    assert [r["n"] for r in saved] == ["3", "1", "2"]
    assert float(saved[0]["test_dice_stream_std"]) == pytest.approx(stream.std(ddof=1))


def test_report_keeps_apart_runs_of_one_label_that_differ_in_more_than_their_seed(tmp_path):
    """An experiment's fixed label (`D-Flow`) over seeds and two `data.train_label_every`: one group
    per setting (its overrides in any order, its folders' names aside), named by the override that
    tells it apart, its mean and sample std worked out by hand; the race table has a row for each."""
    from dflow.report import report

    runs = [(1, 1, 0.80), (2, 1, 0.84), (1, 5, 0.70), (2, 5, 0.74), (3, 5, 0.78)]
    for i, (seed, every, dice) in enumerate(runs):
        run = tmp_path / "sweep" / str(i)
        (run / ".hydra").mkdir(parents=True)
        overrides = ["experiment=spl_dflow_bce", f"seed={seed}", f"data.train_label_every={every}", f"run_name=r{i}"]
        (run / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump(overrides[::-1] if i == 4 else overrides))
        (run / ".hydra" / "hydra.yaml").write_text(yaml.safe_dump({"hydra": {"runtime": {"choices": {"model": "d"}}}}))
        (run / "metrics.json").write_text(json.dumps({"label": "D-Flow", "test/dice_stream": dice}))
    race = {"rounds": 5, "models": {"d": {"ms": 3.0, "engine": "onnxruntime", "precision": "fp32"}}}
    race["models"]["d"].update(ratio=0.6, ratio_low=0.5, ratio_high=0.7)
    (tmp_path / "bench.json").write_text(json.dumps({"cpu_class": "x", "race": race, "models": {}}))
    result = report(tmp_path / "sweep", benches={"cpu": tmp_path / "bench.json"})
    groups = {g["label"]: g for g in result["groups"]}
    assert list(groups) == ["D-Flow (data.train_label_every=1)", "D-Flow (data.train_label_every=5)"]
    every1, every5 = groups.values()
    assert every1["n"] == 2 and every1["test_dice_stream"]["mean"] == pytest.approx(0.82)
    assert every1["test_dice_stream"]["std"] == pytest.approx(0.02 * 2**0.5)  # sqrt((0.02² + 0.02²) / 1)
    assert every5["n"] == 3 and every5["test_dice_stream"]["mean"] == pytest.approx(0.74)
    assert every5["test_dice_stream"]["std"] == pytest.approx(0.04)  # sqrt((0.04² + 0 + 0.04²) / 2)
    text = (tmp_path / "sweep" / "report.md").read_text()
    assert "| D-Flow (data.train_label_every=5) | 3 | 0.740 ± 0.040 |" in text
    assert "| d: D-Flow (data.train_label_every=1) | 2 |" in text
    saved = list(csv.DictReader((tmp_path / "sweep" / "groups.csv").open()))
    assert [(r["label"], r["n"]) for r in saved] == [(g["label"], str(g["n"])) for g in groups.values()]


def test_report_groups_runs_named_one_by_one_that_differ_only_in_seed_and_run_name(tmp_path):
    """Two runs started one by one (`seed=1 run_name=a`, `seed=2 run_name=b`), no experiment label: the
    docs' one group over seeds, labelled by what they share, its mean and sample std worked out by hand."""
    from dflow.report import report

    for i, (seed, dice) in enumerate([(1, 0.80), (2, 0.84)]):
        run = tmp_path / "runs" / str(i)
        (run / ".hydra").mkdir(parents=True)
        overrides = ["model=dflow_small", f"seed={seed}", f"run_name=try{seed}"]
        (run / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump(overrides))
        (run / "metrics.json").write_text(json.dumps({"test/dice_stream": dice}))
    result = report(tmp_path / "runs")
    assert [(g["label"], g["n"]) for g in result["groups"]] == [("model=dflow_small", 2)]
    stats = result["groups"][0]["test_dice_stream"]
    assert stats["mean"] == pytest.approx(0.82) and stats["std"] == pytest.approx(0.02 * 2**0.5)
    assert "| model=dflow_small | 2 | 0.820 ± 0.028 |" in (tmp_path / "runs" / "report.md").read_text()


def test_report_groups_runs_whose_overrides_were_typed_in_another_order(tmp_path):
    """`model=dflow_small loss=focal seed=1` and `loss=focal model=dflow_small seed=2` differ only in
    their seed: one group, labelled by the first run's overrides."""
    from dflow.report import report

    for i, overrides in enumerate(
        [["model=dflow_small", "loss=focal", "seed=1"], ["loss=focal", "model=dflow_small", "seed=2"]]
    ):
        run = tmp_path / "runs" / str(i)
        (run / ".hydra").mkdir(parents=True)
        (run / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump(overrides))
        (run / "metrics.json").write_text(json.dumps({"test/dice_stream": 0.80 + 0.04 * i}))
    result = report(tmp_path / "runs")
    assert [(g["label"], g["n"]) for g in result["groups"]] == [("model=dflow_small loss=focal", 2)]
    assert result["groups"][0]["test_dice_stream"]["mean"] == pytest.approx(0.82)


def test_report_marks_a_dead_run_and_the_group_it_belongs_to(tmp_path):
    """A run whose metrics.json holds dflow.train's `degenerate` verdict: its row says why, the
    column appears only then, and its group's label counts it."""
    from dflow.report import report

    for seed, verdict in ((1, None), (2, "predicts no target on every val frame of all 4 validation(s)")):
        run = tmp_path / "sweep" / str(seed)
        (run / ".hydra").mkdir(parents=True)
        (run / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump(["model=dflow_cpu", f"seed={seed}"]))
        metrics = {"test/dice_stream": 0.0 if verdict else 0.8, **({"degenerate": verdict} if verdict else {})}
        (run / "metrics.json").write_text(json.dumps(metrics))
    result = report(tmp_path / "sweep")
    assert [r["degenerate"] for r in result["rows"]] == [None, verdict]
    text = (tmp_path / "sweep" / "report.md").read_text()
    assert "| Dead model |" in text and f"| {verdict} |" in text
    assert "| model=dflow_cpu (1 dead) | 2 |" in text
    (tmp_path / "sweep" / "2").rename(tmp_path / "two")  # the live run alone: no such column
    report(tmp_path / "sweep")
    assert "Dead model" not in (tmp_path / "sweep" / "report.md").read_text()


def test_the_race_table_gathers_seeds_benches_and_the_shifted_scores_of_each_model(tmp_path):
    """Two models, two seeds each, a bench per CPU class and a dflow.eval on shifted data: one
    row per model with the bench's fastest deployable ms and ratio, and the mean ± sample std of
    each Dice over the seeds (worked out here with numpy); a model no bench timed has no row."""
    from dflow.report import main

    dice = {("context_flow", 1): 0.90, ("context_flow", 2): 0.86, ("fastscnn", 1): 0.88, ("fastscnn", 2): 0.84}
    models = {}
    for (model, seed), value in dice.items():
        run = tmp_path / "runs" / f"{model}_{seed}"
        (run / ".hydra").mkdir(parents=True)
        (run / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump([f"model={model}", f"seed={seed}"]))
        hydra = {"hydra": {"runtime": {"choices": {"model": model}}}}
        (run / ".hydra" / "hydra.yaml").write_text(yaml.safe_dump(hydra))
        metrics = {"test/dice_stream": value, "test/dice_exact_stream": value + 0.01}
        metrics["test/temporal_agreement_stream"] = 0.95
        (run / "metrics.json").write_text(json.dumps(metrics))
        (run / "history.csv").write_text(f"epoch,elapsed_s\n0,{60 * seed}\n")
        models[f"{model}_{seed}"] = {"checkpoint": str(run / "checkpoints" / "best.ckpt"), "dice_stream": value - 0.1}
    other = tmp_path / "runs" / "dflow_small_1"  # no bench timed it: no row
    (other / ".hydra").mkdir(parents=True)
    (other / ".hydra" / "hydra.yaml").write_text(yaml.safe_dump({"hydra": {"runtime": {"choices": {"model": "x"}}}}))
    (other / "metrics.json").write_text(json.dumps({"test/dice_stream": 0.5}))
    (tmp_path / "shifted").mkdir()
    (tmp_path / "shifted" / "metrics.json").write_text(json.dumps({"split": "test", "models": models}))
    benches = []
    for name, ms in (("AVX-512", 3.0), ("robot", 21.0)):
        race = {"baseline": "fastscnn", "rounds": 5, "models": {}}
        race["models"]["context_flow"] = {"engine": "onnxruntime", "precision": "fp32", "threads": 2, "ms": ms}
        race["models"]["context_flow"].update(ratio=0.6, ratio_low=0.5, ratio_high=0.7)
        race["models"]["fastscnn"] = {"engine": "openvino", "precision": "int8", "threads": 2, "ms": ms / 0.6}
        race["models"]["fastscnn"].update(ratio=1.0, ratio_low=1.0, ratio_high=1.0)
        sizes = {"context_flow": {"params": 217329, "flops_per_frame": 0.23e9}, "fastscnn": {"params": 1135473}}
        bench = {"cpu_class": f"{name} class", "race": race, "models": sizes}
        (tmp_path / f"{name}.json").write_text(json.dumps(bench))
        benches += ["--bench", f"{name}={tmp_path / f'{name}.json'}"]
    main([str(tmp_path / "runs"), "--eval", f"shifted={tmp_path / 'shifted'}", *benches])
    text = (tmp_path / "runs" / "race.md").read_text()
    rows = [line for line in text.splitlines() if line.startswith("| context_flow") or line.startswith("| fastscnn")]
    assert len(rows) == 2 and "| x |" not in text
    flow = np.array([0.90, 0.86])
    cells = rows[0].split(" | ")
    assert cells[2:4] == ["217,329", "0.23"]
    assert (
        cells[4] == "3.0 (onnxruntime fp32; 0.60x (0.50-0.70))"
        and cells[5] == "21.0 (onnxruntime fp32; 0.60x (0.50-0.70))"
    )
    assert cells[6] == f"{flow.mean():.3f} ± {flow.std(ddof=1):.3f}"
    assert cells[7] == f"{flow.mean() + 0.01:.3f} ± {flow.std(ddof=1):.3f}"
    assert cells[8] == f"{flow.mean() - 0.1:.3f} ± {flow.std(ddof=1):.3f}"
    assert cells[10].rstrip(" |") == f"{1.5:.1f} ± {np.std([1, 2], ddof=1):.1f}"  # minutes of seeds 1 and 2
    assert (
        "- AVX-512: AVX-512 class, 5 rounds" in text and "### The race" in (tmp_path / "runs" / "report.md").read_text()
    )


def test_report_adds_a_dflow_eval_of_its_runs_as_columns(tmp_path, capsys):
    """--eval shifted=<folder>: each run's scores in that dflow.eval result (matched by its
    checkpoint's run folder; engine rows and other runs' checkpoints left out), and their mean."""
    from dflow.report import ReportError, main, report

    shifted = {"0": 0.70, "1": 0.74, "2": 0.66}
    models = {}
    for i, (seed, dice) in enumerate(shifted.items()):
        run = tmp_path / "sweep" / str(i)
        (run / ".hydra").mkdir(parents=True)
        (run / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump(["model=dflow_small", f"seed={seed}"]))
        (run / "metrics.json").write_text(json.dumps({"test/dice_stream": 0.8}))
        checkpoint = str(run / "checkpoints" / "epoch003.ckpt")
        label = "D-Flow_small" if i == 0 else f"D-Flow_small ({i + 1})"
        models[label] = {"checkpoint": checkpoint, "dice_stream": dice, "dice": dice + 0.01, "dice_exact_stream": dice}
        models[f"{label} @ openvino"] = {"checkpoint": checkpoint, "dice_stream": 0.0, "engine": "openvino"}
    models["elsewhere"] = {"checkpoint": str(tmp_path / "other" / "checkpoints" / "a.ckpt"), "dice_stream": 0.1}
    (tmp_path / "eval").mkdir()
    (tmp_path / "eval" / "metrics.json").write_text(json.dumps({"split": "test", "models": models}))
    result = report(tmp_path / "sweep", evals={"shifted": tmp_path / "eval"})
    assert [r["shifted_dice_stream"] for r in result["rows"]] == list(shifted.values())
    assert [r["shifted_dice"] for r in result["rows"]] == pytest.approx([v + 0.01 for v in shifted.values()])
    (group,) = result["groups"]
    values = np.array(list(shifted.values()))
    assert group["shifted_dice_stream"]["mean"] == pytest.approx(values.mean())
    assert group["shifted_dice_stream"]["std"] == pytest.approx(values.std(ddof=1))
    main([str(tmp_path / "sweep"), "--eval", f"shifted={tmp_path / 'eval'}"])
    assert "shifted: Dice (streaming)" in capsys.readouterr().out
    (tmp_path / "lone" / "r").mkdir(parents=True)
    (tmp_path / "lone" / "r" / "metrics.json").write_text(json.dumps({"test/dice_stream": 0.8}))
    with pytest.raises(ReportError, match=r"--eval shifted=.*none of its checkpoints belongs to a run"):
        report(tmp_path / "lone", evals={"shifted": tmp_path / "eval"})
    with pytest.raises(SystemExit):
        main([str(tmp_path / "sweep"), "--eval", "no-name"])
    assert "expected NAME=FOLDER" in capsys.readouterr().err


def test_eval_refuses_to_score_a_run_on_other_data_unless_asked(table_sweep):
    base, sweep = table_sweep
    other = ("debug=smoke", "data.smoke_synthetic.seed=7", *paths_under(base))
    result = run_module("dflow.eval", f"runs={sweep}", *other, cwd=base)
    assert result.returncode == 2, result.stderr[-2000:]
    line = result.stderr.strip().splitlines()[-1]
    assert "was trained on the synthetic spl set" in line and "seed0" in line and "seed7" in line, line
    assert "allow_other_data=true" in line and "Traceback" not in result.stderr


def test_report_refuses_runs_of_two_data_sets_in_one_table_unless_asked(tmp_path):
    from dflow.report import ReportError, report

    for name, seed in (("a", 0), ("b", 0), ("c", 1)):
        run = tmp_path / "sweep" / name
        (run / ".hydra").mkdir(parents=True)
        data = {"name": "spl", "root": None, "synthetic": {"scale": 0.01, "seed": seed}}
        (run / ".hydra" / "config.yaml").write_text(yaml.safe_dump({"data": data}))
        (run / "metrics.json").write_text(json.dumps({"test/dice_stream": 0.8}))
    with pytest.raises(ReportError, match="2 data sets .*seed0.*seed1.*--allow-other-data"):
        report(tmp_path / "sweep")
    assert len(report(tmp_path / "sweep", allow_other_data=True)["rows"]) == 3


def test_eval_warns_when_a_run_was_trained_at_another_size_or_on_other_labels(tmp_path, caplog):
    """A run scored with other data settings on purpose: each setting that differs is named, the
    labels scored against among them (SPL's label folder, SMD's label kind)."""
    from dflow.eval import check_run_data

    (tmp_path / ".hydra").mkdir()
    trained = {"name": "spl", "width": 64, "height": 48, "clip_len": 4, "label_dir": "labels"}
    (tmp_path / ".hydra" / "config.yaml").write_text(yaml.safe_dump({"data": trained}))
    with caplog.at_level(logging.WARNING):
        check_run_data(tmp_path, {**trained, "width": 32, "label_dir": "exact"}, allow_other_data=True)
    assert "data.width=64 (here 32), data.label_dir=labels (here exact)" in caplog.text
    caplog.clear()
    check_run_data(tmp_path, trained, allow_other_data=True)
    assert "was trained with" not in caplog.text


def test_eval_judges_a_checkpoint_without_its_run_folder_by_the_data_it_carries(caplog):
    """The pretrained checkpoint (SPL at 320x240, clips of 4) has no run folder: scored on SMD it is
    refused unless asked for, and at another size it is scored with a warning naming the size."""
    import torch

    from dflow.eval import EvalError, check_run_data
    from dflow.models.pretrained import resolve

    ckpt = resolve("pretrained:context_flow_spl")
    carried = torch.load(ckpt, weights_only=True)["dflow"]["deploy"]
    spl = {"name": "spl", "width": 320, "height": 240, "clip_len": 4}
    with pytest.raises(EvalError, match="was trained on spl data, and this evaluation scores smd: give data=spl"):
        check_run_data(ckpt.parent.parent, {**spl, "name": "smd"}, ckpt=ckpt, deployed=carried)
    with caplog.at_level(logging.WARNING):
        check_run_data(ckpt.parent.parent, spl, ckpt=ckpt, deployed=carried)
        assert "was trained with" not in caplog.text
        check_run_data(ckpt.parent.parent, {**spl, "width": 64, "height": 48}, ckpt=ckpt, deployed=carried)
    assert "data.width=320 (here 64), data.height=240 (here 48)" in caplog.text


def test_eval_reads_a_checkpoint_once_and_a_damaged_one_in_one_line(tmp_path, monkeypatch):
    """load_task reads the checkpoint with one torch.load (it read it twice); a damaged file is
    still refused in read_checkpoint's one line."""
    import torch

    from dflow.errors import CheckpointError
    from dflow.eval import load_task
    from dflow.models.pretrained import resolve

    ckpt = resolve("pretrained:context_flow_spl")
    loads, load = [], torch.load
    monkeypatch.setattr(torch, "load", lambda *args, **kwargs: loads.append(args[0]) or load(*args, **kwargs))
    task = load_task("pretrained", {"ckpt": ckpt}, None)
    assert len(loads) == 1 and task.hparams["model"]["name"]  # Lightning reads it through a file object
    damaged = tmp_path / "damaged.ckpt"
    damaged.write_bytes(ckpt.read_bytes()[:1000])
    with pytest.raises(CheckpointError) as refused:
        load_task("damaged", {"ckpt": damaged}, None)
    assert str(refused.value).startswith(f"{damaged}: cannot be read as a checkpoint (")
    assert "\n" not in str(refused.value)


def test_eval_reads_a_pretrained_checkpoint_once_for_its_data_check_and_its_scores(monkeypatch, compose_config):
    """ckpt_path=pretrained:<name> has no run folder: the data check judges it by the settings it
    carries, from the one torch.load that also gives the scored task (it read the file twice)."""
    import torch

    from dflow.eval import entries, load_task

    cfg = compose_config(["ckpt_path=pretrained:context_flow_spl"], config_name="eval", return_hydra_config=False)
    loads, load = [], torch.load
    monkeypatch.setattr(torch, "load", lambda *args, **kwargs: loads.append(args[0]) or load(*args, **kwargs))
    ((label, source),) = entries(cfg)
    task = load_task(label, source, cfg)
    assert len(loads) == 1 and label == "context_flow_spl" and task.hparams["model"]["name"]


@pytest.mark.parametrize("out", ["file", "file/sub"])
def test_report_into_a_folder_behind_a_file_says_so_in_one_line(tmp_path, capsys, out):
    from dflow.report import main

    (tmp_path / "runs" / "r1").mkdir(parents=True)
    (tmp_path / "runs" / "r1" / "metrics.json").write_text(json.dumps({"test/dice_stream": 0.8}))
    (tmp_path / "file").write_text("x")
    with pytest.raises(SystemExit) as stopped:
        main([str(tmp_path / "runs"), "--out", str(tmp_path / out)])
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert stopped.value.code == 2 and (tmp_path / "file").read_text() == "x"
    assert line.startswith(f"dflow.report: cannot write into {tmp_path / out} (") and "another --out" in line
