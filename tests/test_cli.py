"""The `dflow` command: one entry point that runs each `python -m dflow.X` command as it is."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import pytest

from dflow.cli import COMMANDS
from tests.conftest import run_module


def test_dflow_help_lists_every_command_with_a_line_each(tmp_path):
    result = run_module("dflow", "--help", cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-2000:]
    lines = result.stdout.splitlines()
    names = {"train", "eval", "predict", "export", "runtime", "bench", "data", "plugins", "summary", "report"}
    for name in names:
        assert any(line.split()[:1] == [name] and len(line.split()) > 3 for line in lines), name
    assert set(COMMANDS) == names


def test_a_command_runs_as_its_module_does(tmp_path):
    """`python -m dflow summary ...` prints what `python -m dflow.summary ...` prints (a Hydra
    command), and `dflow bench --help` is bench's own usage (an argparse one)."""
    args = ["model=dflow_small", "data.width=32", "data.height=24", f"paths.log_dir={tmp_path / 'logs'}"]
    via_dflow = run_module("dflow", "summary", *args, cwd=tmp_path)
    direct = run_module("dflow.summary", *args, cwd=tmp_path)
    assert via_dflow.returncode == 0 == direct.returncode, via_dflow.stderr[-2000:]
    first, second = (json.loads(r.stdout.strip().splitlines()[-1]) for r in (via_dflow, direct))
    assert first == second and first["model"] == "dflow_small"
    usage = run_module("dflow", "bench", "--help", cwd=tmp_path)
    assert usage.returncode == 0 and "--engines" in usage.stdout and "--profile" in usage.stdout


def test_summary_reports_a_mistake_as_train_and_eval_do(tmp_path):
    """A mistyped option, a value the model refuses, a key it does not take: one line each, exit
    code 2 (three command lines in one process: a process start costs seconds)."""
    cases = [["model=dflow_smal"], ["model=dflow", "model.kernel_size=4"], ["model=dflow", "+model.hidden=3"]]
    script = (
        "import contextlib, io, json\n"
        "from dflow.cli import main\n"
        f"for args in {cases!r}:\n"
        "    err = io.StringIO()\n"
        "    with contextlib.redirect_stderr(err):\n"
        "        try:\n"
        "            code = main(['summary', *args])\n"
        "        except SystemExit as stop:\n"
        "            code = stop.code\n"
        "    print(json.dumps([code, err.getvalue()]))\n"
    )
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=tmp_path, timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    reports = [json.loads(line) for line in result.stdout.strip().splitlines()[-3:]]
    says = [
        "dflow.summary: model=dflow_smal: no such model config; did you mean dflow_small? options: ",
        "dflow.summary: model.kernel_size: 4 is not allowed; it must be an odd integer >= 1",
        "dflow.summary: model.hidden: model=dflow takes no such key; its keys: colours, ",
    ]
    for (code, stderr), line in zip(reports, says, strict=True):
        assert code == 2 and len(stderr.strip().splitlines()) == 1 and stderr.startswith(line), stderr[-2000:]


def test_an_unknown_command_names_the_closest(tmp_path):
    result = run_module("dflow", "trian", "model=dflow_small", cwd=tmp_path)
    assert result.returncode == 2 and "no command 'trian'; did you mean train?" in result.stderr


def test_the_console_script_is_installed():
    script = shutil.which("dflow") or shutil.which("dflow", path=str(__import__("pathlib").Path(sys.executable).parent))
    assert script, "the dflow console script is not on PATH: pip install -e . installs it"
    result = subprocess.run([script, "--help"], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0 and "usage: dflow <command>" in result.stdout


def test_step_progress_in_a_log_says_how_far_at_every_tenth():
    import io

    from dflow.data.progress import StepProgress

    log = io.StringIO()  # not a terminal: plain lines
    with StepProgress("synthetic spl", 20, "sequences", stream=log) as progress:
        for i in range(20):
            progress.advance(f"seq_{i:02d}")
    lines = log.getvalue().splitlines()
    assert lines[0] == "synthetic spl: 1/20 sequences (seq_00)"  # the first step, then every tenth
    assert lines[-1] == "synthetic spl: 20/20 sequences (seq_19)"
    assert len(lines) == 11 and lines[1] == "synthetic spl: 2/20 sequences (seq_01)"
    log = io.StringIO()
    with StepProgress("bench", 3, "runs", stream=log) as progress:
        for _ in range(3):
            progress.advance()
    assert log.getvalue().splitlines() == ["bench: 1/3 runs", "bench: 2/3 runs", "bench: 3/3 runs"]


def test_bench_and_runtime_bench_read_a_threads_list_alike(capsys):
    """`--threads` of `dflow bench` and `dflow runtime bench`: "all" is this machine's CPUs in both
    (bench's help), and a count that is not one is a usage error (argparse's exit code 2 and line),
    not a traceback after parsing (int('two'), torch.set_num_threads(0))."""
    import os

    from dflow.bench import parser as bench
    from dflow.runtime import parser as runtime

    def threads(*args: str):
        try:
            return (bench() if args[0] == "bench" else runtime()).parse_args(args[1:]).threads
        except SystemExit as stopped:
            return stopped.code, capsys.readouterr().err.strip().splitlines()[-1]

    cpus = os.cpu_count() or 1
    assert threads("bench", "--threads", "1,all") == [1, cpus] and threads("bench") == [cpus]
    assert threads("runtime", "bench", "--threads", "1,all") == [1, cpus]
    assert threads("runtime", "bench") == [2, 1]  # its default, in order
    for wrong in ("two", "0", "1,x", "-1"):
        code, line = threads("bench", "--threads", wrong)
        assert code == 2 and "error: argument --threads:" in line, (wrong, line)
    for wrong in ("two", "1,x"):
        code, line = threads("runtime", "bench", "--threads", wrong)
        assert code == 2 and "error: argument --threads:" in line, (wrong, line)
    # 0 or less: OpenVINO's choice (0), as dflow-stream's and runtime segment's --threads (runtime.cpp)
    assert threads("runtime", "bench", "--threads", "0") == threads("runtime", "bench", "--threads", "-3") == [0]
    assert threads("runtime", "bench", "--threads=2,-1,0") == [2, 0]


def test_a_threads_list_that_starts_with_a_negative_count_is_read_without_an_equals_sign(monkeypatch, capsys):
    """`--threads -3,1` is `--threads=-3,1`: argparse took `-3,1` for an option ("expected one argument")."""
    import dflow.runtime
    from dflow.bench import main as bench

    read = []
    monkeypatch.setattr(dflow.runtime, "measured", lambda args: read.append(args.threads))
    assert dflow.runtime.main(["bench", "--threads", "-3,1"]) == 0 and read == [[0, 1]]
    with pytest.raises(SystemExit) as stopped:  # dflow bench's counts are 1 or more: its own line says so
        bench(["--threads", "-3,1"])
    line = capsys.readouterr().err.strip().splitlines()[-1]
    assert stopped.value.code == 2 and "argument --threads: -3: give thread counts" in line, line


@pytest.mark.parametrize("command", ["predict", "bench"])
def test_predict_and_bench_read_device_alike(command, monkeypatch, capsys):
    """`--device` of `dflow predict` and `dflow bench`: cpu or cuda (bench's choices), and cuda where no
    GPU is visible refused in one line as training refuses trainer.accelerator=cuda: a usage error
    (exit 2) naming the flag, not a torch traceback after the model loads."""
    import torch

    from dflow.bench import main as bench
    from dflow.errors import ConfigError
    from dflow.predict import main as predict
    from dflow.training.validate import check_trainer

    def stop(value: str) -> tuple[int, str]:
        argv = ["missing.xml", "frames", "--device", value] if command == "predict" else ["--device", value]
        with pytest.raises(SystemExit) as stopped:
            (predict if command == "predict" else bench)(argv)
        return stopped.value.code, capsys.readouterr().err.strip().splitlines()[-1]

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    for value in ("gpu", "CPU", "cuda"):
        code, line = stop(value)
        assert code == 2 and "error: argument --device:" in line and "cpu" in line, (value, line)
    with pytest.raises(ConfigError, match="trainer.accelerator: cuda asks for a CUDA GPU and none is visible"):
        check_trainer({"accelerator": "cuda"})


@pytest.mark.parametrize(
    ("command", "flag"),
    [
        ("runtime", "--frames"),
        ("runtime", "--rounds"),
        ("data", "--count"),
        ("data", "--columns"),
        ("bench", "--frames"),
    ],
)
def test_a_count_under_1_is_refused_as_a_usage_error(command, flag, capsys):
    """`dflow runtime bench --frames/--rounds` and `dflow data preview --count/--columns` under 1 are
    refused by argparse in one line naming the flag (exit 2), as bench refuses --frames 0 and data
    import --every 0; they stopped with a traceback (an empty stack, IndexError, ZeroDivisionError)."""
    from dflow.bench import main as bench
    from dflow.data.__main__ import main as data
    from dflow.runtime import main as runtime

    argv = {"runtime": ["bench", "--build", "no-build"], "data": ["preview", "data=spl"], "bench": []}[command]
    for value in ("0", "-1", "two"):
        with pytest.raises(SystemExit) as stopped:
            {"runtime": runtime, "data": data, "bench": bench}[command]([*argv, flag, value])
        line = capsys.readouterr().err.strip().splitlines()[-1]
        assert stopped.value.code == 2 and f"error: argument {flag}: {value}: " in line, line


def test_runtime_bench_reads_format_and_classes_as_segment_and_bench_do(capsys):
    """`dflow runtime bench --format` takes any case, as `segment` and dflow-stream do, and a --classes
    item that is no class is a usage error naming it (exit 2), as bench's lists are; AVX9 was a traceback."""
    from dflow.runtime import parser

    segment = parser().parse_args(["segment", "m.xml", "--input", "x", "--size", "64x48", "--format", "YUYV"])
    assert parser().parse_args(["bench", "--format", "YUYV"]).format == segment.format == "yuyv"
    assert parser().parse_args(["bench", "--classes", "own,AVX2"]).classes == ["own", "AVX2"]
    with pytest.raises(SystemExit) as stopped:
        parser().parse_args(["bench", "--classes", "own,AVX9"])
    line = capsys.readouterr().err.strip().splitlines()[-1]
    assert stopped.value.code == 2 and "error: argument --classes: AVX9: choose from own, " in line, line
