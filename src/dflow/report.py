"""Gather training runs into one table and plot their learning curves: `python -m dflow.report <dir>`.

Runs that differ only in their seed form a group, reported as mean ± standard deviation, so a
recipe is judged over its seeds, not by one lucky run. Usage: docs/evaluation.md#dflow-report.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import re
import statistics
from pathlib import Path
from typing import Any

from dflow.data.staging import output_folder
from dflow.errors import UserError, user_errors
from dflow.evaluation.runs import overrides_of, read_metrics, resolved_run_data, run_label, run_model, train_runs
from dflow.output.tables import markdown_table, table_cell, write_csv_rows

# (column key, heading, format) of report.md; report.csv has the raw values of the same keys
COLUMNS = (
    ("label", "Run", "{}"),
    ("overrides", "Overrides", "{}"),
    ("degenerate", "Dead model", "{}"),
    ("params", "Params", "{:,.0f}"),
    ("epochs", "Epochs", "{:.0f}"),
    ("train_minutes", "Train min", "{:.1f}"),
    ("best_val_dice_stream", "Best val Dice (streaming)", "{:.3f}"),
    ("best_val_dice", "Best val Dice (window)", "{:.3f}"),
    ("best_val_loss", "Best val loss", "{:.4f}"),
    ("test_dice_stream", "Test Dice (streaming)", "{:.3f}"),
    ("test_dice_stream_first", "first frames", "{:.3f}"),
    ("test_dice_stream_last", "last frames", "{:.3f}"),
    ("test_dice", "Test Dice (window)", "{:.3f}"),
    ("test_dice_exact", "Test Dice (exact)", "{:.3f}"),
    ("test_dice_exact_stream", "Test Dice (exact, streaming)", "{:.3f}"),
    ("test_iou", "Test IoU", "{:.3f}"),
    ("test_silhouette", "Test silhouette", "{:.1%}"),
    ("test_temporal_agreement", "Temporal agreement", "{:.3f}"),
    ("test_temporal_agreement_stream", "Temporal agreement (streaming)", "{:.3f}"),
    ("ms_per_frame", "ms / frame", "{:.1f}"),
)


# the columns that are a run's settings, not its measurements: never averaged
SETTINGS = ("label", "overrides", "degenerate")


def of_one_run(override: str) -> bool:
    """True for an override that tells one run of a recipe from another: its `seed=N`, its `run_name=`
    (a folder's name)."""
    return override.startswith(("seed=", "run_name="))


def group_label(row: dict[str, Any]) -> str:
    """A run's label with its `of_one_run` overrides taken out: the runs of one recipe share it
    (`defaults` for runs whose only overrides are those)."""
    return " ".join(word for word in str(row["label"]).split() if not of_one_run(word)) or "defaults"


def recipe(row: dict[str, Any]) -> tuple[str, ...]:
    """A run's overrides less its `of_one_run` ones, sorted: the runs that differ only in their seed share them."""
    shown = str(row.get("overrides") or "").split()
    return tuple(sorted(o for o in shown if not of_one_run(o)))


def group_names(keys: list[tuple[str, tuple[str, ...]]]) -> dict[tuple[str, tuple[str, ...]], str]:
    """Each (label, recipe) group's shown name: its label, with the overrides that tell it from the
    other groups of that label in brackets (an experiment's fixed label is the same whatever else changed)."""
    common: dict[str, set[str]] = {}
    for label, overrides in keys:
        common[label] = common[label] & set(overrides) if label in common else set(overrides)
    names = {}
    for label, overrides in keys:
        extra = [o for o in overrides if o not in common[label]]
        names[(label, overrides)] = f"{label} ({' '.join(extra)})" if extra else label
    return names


def group_rows(rows: list[dict[str, Any]], columns: tuple = COLUMNS) -> list[dict[str, Any]]:
    """Runs grouped by `group_label` and `recipe`, in order of first appearance: for each group its
    name (`group_names`), runs, n, and every measured column as {"mean", "std" (sample, None for one run), "n"}."""
    groups: dict[tuple[tuple[str, ...], tuple[str, ...]], list[dict[str, Any]]] = {}
    for row in rows:
        # a label made of the overrides has them in the order they were typed: any order is one recipe
        groups.setdefault((tuple(sorted(group_label(row).split())), recipe(row)), []).append(row)
    keys = [(group_label(members[0]), overrides) for (_, overrides), members in groups.items()]
    names = group_names(keys)
    found = []
    for group, members in zip(keys, groups.values(), strict=True):
        entry: dict[str, Any] = {"label": names[group], "runs": [m["run"] for m in members], "n": len(members)}
        entry["dead"] = sum(1 for m in members if m.get("degenerate"))
        for key, _, _ in columns:
            if key in SETTINGS:
                continue
            values = [float(m[key]) for m in members if isinstance(m.get(key), int | float) and not math.isnan(m[key])]
            if values:
                std = statistics.stdev(values) if len(values) > 1 else None
                entry[key] = {"mean": statistics.fmean(values), "std": std, "n": len(values)}
        found.append(entry)
    return found


def groups_markdown(groups: list[dict[str, Any]], columns: tuple = COLUMNS) -> str:
    """Mean ± std (n) per group and column, for the groups of more than one run."""
    shown = [g for g in groups if g["n"] > 1]
    if not shown:
        return ""
    columns = [c for c in columns if c[0] not in SETTINGS and any(c[0] in g for g in shown)]
    rows = []
    for group in shown:
        cells = []
        for key, _, fmt in columns:
            stats = group.get(key)
            partial = stats and stats["std"] is not None and stats["n"] != group["n"]
            cells.append(mean_std(stats, fmt) + (f" (n={stats['n']})" if partial else ""))
        dead = f" ({group['dead']} dead)" if group.get("dead") else ""
        rows.append([f"{group['label']}{dead}", group["n"], *cells])
    table = markdown_table(["Label", "n", *(h for _, h, _ in columns)], rows)
    return "\n### By label, over seeds: mean ± standard deviation\n\n" + table + "\n"


def write_groups_csv(groups: list[dict[str, Any]], path: Path, columns: tuple = COLUMNS) -> None:
    keys = [k for k, _, _ in columns if k not in SETTINGS]
    parts = ("mean", "std")
    rows = (
        {"label": g["label"], "n": g["n"], **{f"{k}_{p}": g[k][p] for k in keys if k in g for p in parts}}
        for g in groups
    )
    write_csv_rows(path, ["label", "n"] + [f"{k}_{p}" for k in keys for p in parts], rows)


class ReportError(UserError, ValueError):
    """The folder given to dflow.report holds nothing to report; the message says what is expected."""


def read_history(run_dir: Path) -> list[dict[str, float]]:
    path = run_dir / "history.csv"
    if not path.is_file():
        return []
    with path.open(newline="") as handle:
        return [{k: float(v) for k, v in row.items() if v not in ("", None)} for row in csv.DictReader(handle)]


def run_row(run_dir: Path) -> dict[str, Any]:
    metrics = read_metrics(run_dir)
    history = read_history(run_dir)
    val_losses = [r["val/loss"] for r in history if "val/loss" in r]
    streamed = "best_val_dice_stream" in metrics or "val/dice_stream" in metrics
    return {
        "run": str(run_dir),
        "label": run_label(run_dir),
        "model": run_model(run_dir),
        "overrides": " ".join(overrides_of(run_dir)),
        "degenerate": metrics.get("degenerate"),  # what dflow.train found dead, else None
        "params": metrics.get("profile/params"),
        "epochs": len(history) or None,
        "train_minutes": history[-1]["elapsed_s"] / 60 if history and "elapsed_s" in history[-1] else None,
        "best_val_dice_stream": metrics.get("best_val_dice_stream", metrics.get("val/dice_stream")),
        # runs whose checkpoint was chosen by window Dice (older runs, or that monitor) have this
        "best_val_dice": metrics.get("best_val_dice", None if streamed else metrics.get("val/dice")),
        "best_val_loss": min(val_losses) if val_losses else None,
        **{key: metrics.get(key.replace("test_", "test/", 1)) for key, _, _ in COLUMNS if key.startswith("test_")},
        "ms_per_frame": metrics.get("profile/ms_per_frame"),
        "history": history,
    }


def markdown(rows: list[dict[str, Any]], columns: tuple = COLUMNS) -> str:
    columns = [c for c in columns if any(r.get(c[0]) not in (None, "") for r in rows)]
    body = [[table_cell(row.get(k), fmt) for k, _, fmt in columns] for row in rows]
    return markdown_table([h for _, h, _ in columns], body) + "\n"


def write_csv(rows: list[dict[str, Any]], path: Path, columns: tuple = COLUMNS) -> None:
    write_csv_rows(path, ["run"] + [k for k, _, _ in columns], rows, extrasaction="ignore")


def plot_learning_curves(rows: list[dict[str, Any]], path: Path) -> dict[str, dict[str, list]]:
    """One panel per run: train and val loss against epoch on a shared loss axis (left), and val
    Dice, streaming and window, on a Dice axis (right). Returns what each panel drew: {run label:
    {series: [(epoch, value), ...]}}."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    columns = min(4, len(rows))
    lines = math.ceil(len(rows) / columns)
    figure, axes = plt.subplots(lines, columns, figsize=(3.4 * columns, 2.7 * lines), squeeze=False, sharey=True)
    drawn: dict[str, dict[str, list]] = {}
    handles: list = []
    for ax, row in zip(axes.flat, rows, strict=False):
        history = row["history"]
        series: dict[str, list] = {}
        dice_ax = ax.twinx()
        dice_ax.set_ylim(0, 1)
        for key, style, on in (
            ("train/loss", "-", ax),
            ("val/loss", "--", ax),
            ("val/dice_stream", "-", dice_ax),
            ("val/dice", ":", dice_ax),
        ):
            points = [(r["epoch"] + 1, r[key]) for r in history if key in r]
            if points:
                colour = "tab:green" if on is dice_ax else None
                on.plot(*zip(*points, strict=True), style, marker="o", markersize=3, label=key, color=colour)
                series[key] = points
        drawn[row["label"]] = series
        if not handles:
            handles = [h for a in (ax, dice_ax) for h in a.get_legend_handles_labels()[0]]
        ax.set_title(row["label"], fontsize=9)
        ax.set_xlabel("epoch")
        ax.grid(alpha=0.3)
        dice_ax.set_ylabel("val Dice", fontsize=8)
        if not history:
            ax.text(0.5, 0.5, "no history.csv", ha="center", va="center", transform=ax.transAxes)
    for ax in axes[:, 0]:
        ax.set_ylabel("loss")
    for ax in list(axes.flat)[len(rows) :]:
        ax.set_visible(False)
    if handles:
        axes.flat[0].legend(handles=handles, fontsize=7)
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)
    return drawn


def read_json(path: Path, given: str, fix: str) -> Any:
    """The JSON in `path`; a ReportError naming what was `given` and the `fix` where it cannot be read."""
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise ReportError(f"{given} cannot be read ({err}); {fix}") from None


# the scores a dflow.eval result adds per run, as (metric in its metrics.json, heading suffix)
EVAL_SCORES = (
    ("dice_stream", "Dice (streaming)"),
    ("dice", "Dice (window)"),
    ("dice_exact_stream", "exact (streaming)"),
)


def eval_columns(name: str, folder: str | Path, rows: list[dict[str, Any]]) -> tuple:
    """Add the scores of the dflow.eval result in `folder` to the rows of the runs it scored
    (matched by their checkpoint's run folder) as `<name>_<metric>`; returns the new columns."""
    path = Path(folder).expanduser()
    path = path / "metrics.json" if path.is_dir() else path
    result = read_json(path, f"--eval {name}={folder}: {path}", "give a result folder of dflow.eval")
    if not isinstance(result, dict) or not isinstance(result.get("models"), dict):
        raise ReportError(f"--eval {name}={folder}: {path} is not a dflow.eval result (no 'models')")
    by_run = {}
    for scores in result["models"].values():
        checkpoint = scores.get("checkpoint") if isinstance(scores, dict) else None
        if checkpoint and "engine" not in scores:
            by_run[Path(checkpoint).expanduser().resolve().parent.parent] = scores
    matched = 0
    for row in rows:
        scores = by_run.get(Path(row["run"]).resolve())
        matched += scores is not None
        for metric, _ in EVAL_SCORES:
            row[f"{name}_{metric}"] = None if scores is None else scores.get(metric)
    if not matched:
        raise ReportError(
            f"--eval {name}={folder}: none of its checkpoints belongs to a run under this folder; "
            "give the result of dflow.eval runs=<this folder>"
        )
    return tuple((f"{name}_{metric}", f"{name}: {heading}", "{:.3f}") for metric, heading in EVAL_SCORES)


def read_bench(name: str, path: str | Path) -> dict[str, Any]:
    """A dflow.bench result with a race (its JSON file), for the race table's column `name`."""
    path = Path(path).expanduser()
    result = read_json(path, f"--bench {name}={path}:", "give an outputs/bench.json")
    if not isinstance(result, dict) or not (result.get("race") or {}).get("models"):
        raise ReportError(f"--bench {name}={path} holds no race: run dflow.bench with fastscnn among its --models")
    return result


def mean_std(stats: dict[str, Any] | None, fmt: str = "{:.3f}") -> str:
    if not stats:
        return "n/a"
    if stats["std"] is None:
        return f"{fmt.format(stats['mean'])} (n=1)"
    return f"{fmt.format(stats['mean'])} ± {fmt.format(stats['std'])}"


def race_table(groups: list[dict[str, Any]], rows: list[dict[str, Any]], benches: dict[str, dict], evals: list[str]):
    """One row per group of runs (seeds of one model) whose model every bench timed: its fastest
    deployable ms per bench (engine; ratio to Fast-SCNN's, median over interleaved rounds), and its
    streaming Dice and temporal agreement as mean ± std over seeds."""
    model_of = {r["run"]: r.get("model") for r in rows}
    columns = [("model", "Model", "{}"), ("runs", "Seeds", "{}"), ("params", "Params", "{:,.0f}")]
    columns += [("gflops", "GFLOP/frame", "{:.2f}")]
    columns += [(f"ms_{n}", f"{n}: ms (engine; x Fast-SCNN)", "{}") for n in benches]
    columns += [("test", "Test Dice, streaming", "{}"), ("exact", "exact labels, streaming", "{}")]
    columns += [(f"eval_{n}", f"{n}, streaming", "{}") for n in evals]
    columns += [("agreement", "Temporal agreement, streaming", "{}"), ("train", "Training min", "{}")]
    table = []
    for group in groups:
        models = {model_of.get(run) for run in group["runs"]}
        model = models.pop() if len(models) == 1 else None
        if model is None or not all(model in b["race"]["models"] for b in benches.values()):
            continue
        first = next(iter(benches.values()))["models"].get(model, {})
        row: dict[str, Any] = {"model": model, "runs": group["n"], "params": first.get("params")}
        row["gflops"] = first["flops_per_frame"] / 1e9 if "flops_per_frame" in first else None
        for name, bench in benches.items():
            r = bench["race"]["models"][model]
            ratio = f"{r['ratio']:.2f}x ({r['ratio_low']:.2f}-{r['ratio_high']:.2f})"
            row[f"ms_{name}"] = f"{r['ms']:.1f} ({r['engine']} {r['precision']}; {ratio})"
        row["test"] = mean_std(group.get("test_dice_stream"))
        row["exact"] = mean_std(group.get("test_dice_exact_stream"))
        for name in evals:
            row[f"eval_{name}"] = mean_std(group.get(f"{name}_dice_stream"))
        row["agreement"] = mean_std(group.get("test_temporal_agreement_stream"))
        row["train"] = mean_std(group.get("train_minutes"), "{:.1f}")
        row["group"] = group["label"]
        table.append(row)
    if not table:
        return ""
    models = [row["model"] for row in table]
    for row in table:  # one model trained two ways is two groups: their names tell the rows apart
        row["model"] = f"{row['model']}: {row['group']}" if models.count(row["model"]) > 1 else row["model"]
    classes = [
        f"- {n}: {b.get('cpu_class') or b.get('device')}, {b['race']['rounds']} rounds" for n, b in benches.items()
    ]
    return "\n".join(["### The race", "", markdown(table, tuple(columns)).rstrip(), "", *classes]) + "\n"


def check_one_data_set(runs: list[Path]) -> None:
    """Refuse runs trained on different data in one table (a typo'd root among a sweep's runs)."""
    from dflow.data.datamodule import data_identity

    seen: dict[str, Path] = {}
    for run_dir in runs:
        seen.setdefault(data_identity(resolved_run_data(run_dir)), run_dir)
    if len(seen) > 1:
        shown = "; ".join(f"{run_dir} on {data}" for data, run_dir in seen.items())
        raise ReportError(
            f"these runs trained on {len(seen)} data sets ({shown}): report them apart, or pass --allow-other-data "
            "to put them in one table on purpose"
        )


def report(
    folder: str | Path,
    out: str | Path | None = None,
    evals: dict[str, str] | None = None,
    benches: dict[str, str] | None = None,
    allow_other_data: bool = False,
) -> dict[str, Any]:
    folder = Path(folder).expanduser()
    if not folder.is_dir():
        raise ReportError(f"{folder} is not a folder; give a run or sweep folder of dflow.train")
    runs = train_runs(folder)
    if not runs:
        raise ReportError(f"{folder} holds no dflow.train run (a folder with metrics.json)")
    if not allow_other_data:
        check_one_data_set(runs)
    rows = [run_row(r) for r in runs]
    columns = COLUMNS
    for name, eval_folder in (evals or {}).items():
        columns = columns + eval_columns(name, eval_folder, rows)
    out_dir = output_folder(Path(out).expanduser() if out else folder, ReportError)
    paths = {
        "markdown": out_dir / "report.md",
        "csv": out_dir / "report.csv",
        "curves": out_dir / "learning_curves.png",
        "groups": out_dir / "groups.csv",
    }
    groups = group_rows(rows, columns)
    read = {name: read_bench(name, path) for name, path in (benches or {}).items()}
    race = race_table(groups, rows, read, list(evals or {})) if read else ""
    paths["markdown"].write_text(markdown(rows, columns) + groups_markdown(groups, columns) + race)
    if race:
        paths["race"] = out_dir / "race.md"
        paths["race"].write_text(race)
    write_csv(rows, paths["csv"], columns)
    write_groups_csv(groups, paths["groups"], columns)
    curves = plot_learning_curves(rows, paths["curves"])
    return {
        "curves": curves,
        "written": {k: str(v) for k, v in paths.items()},
        "rows": [{k: v for k, v in r.items() if k != "history"} for r in rows],
        "groups": groups,
        "columns": [key for key, _, _ in columns],
    }


def _named_folder(text: str) -> tuple[str, str]:
    name, sep, folder = text.partition("=")
    if not sep or not re.fullmatch(r"[A-Za-z][A-Za-z0-9_-]*", name) or not folder:
        raise argparse.ArgumentTypeError(f"expected NAME=FOLDER (e.g. shifted=logs/eval/runs/<run>); got {text!r}")
    return name, folder


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m dflow.report", description=__doc__.split("\n\n")[0])
    parser.add_argument("folder", help="a run or sweep folder of dflow.train")
    parser.add_argument("--out", help="where to write report.md, report.csv and learning_curves.png (default: folder)")
    parser.add_argument(
        "--eval",
        action="append",
        type=_named_folder,
        default=[],
        metavar="NAME=FOLDER",
        help="add the scores of a dflow.eval result folder of these runs as NAME columns (repeatable)",
    )
    parser.add_argument(
        "--bench",
        action="append",
        type=_named_folder,
        default=[],
        metavar="NAME=FILE",
        help="a dflow.bench result (bench.json) with a race, as the race table's NAME column (repeatable: one "
        "per CPU class)",
    )
    parser.add_argument(
        "--allow-other-data", action="store_true", help="gather runs trained on different data sets in one table"
    )
    args = parser.parse_args(argv)
    with user_errors("report"):
        result = report(args.folder, args.out, dict(args.eval), dict(args.bench), args.allow_other_data)
    print(Path(result["written"]["markdown"]).read_text())
    print(json.dumps(result))


if __name__ == "__main__":
    main()
