"""Plugins through both routes (installed packages' entry points, local folders), in subprocesses as a
user runs them, and the failures a user can hit: each must name the plugin, where it was found and
what to do, and leave commands that do not need it working."""

from __future__ import annotations

import inspect
import json
import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from tests.conftest import REPO_ROOT, paths_under
from tests.test_cell_contract import RNN

PLUGIN_GUIDE = REPO_ROOT / "docs" / "plugins.md"  # the plugin walkthrough the README links to
EXAMPLE_PLUGIN = REPO_ROOT / "plugins" / "convgru"
# a plugin's item in a training run: a couple of steps show it trains
LIMITS = ["+trainer.limit_train_batches=2", "+trainer.limit_val_batches=2"]
SMOKE = ["debug=smoke", "model=dflow_small", "test=false", "callbacks=none", "logger=csv", *LIMITS]
# the walkthrough's runs keep their checkpoints, for dflow.eval
WALKTHROUGH = ["debug=smoke", "model=dflow_small", "test=false", "logger=csv", "callbacks.profiler=null", *LIMITS]


def with_plugins(*folders: Path, **extra: str) -> dict[str, str]:
    """The environment for a subprocess that sees these plugin folders (and nothing set from outside)."""
    env = {k: v for k, v in os.environ.items() if k != "DFLOW_PLUGIN_PATH"}
    return {**env, "DFLOW_PLUGIN_PATH": os.pathsep.join(str(f) for f in folders), **extra}


def run(module: str, *args: str, cwd: Path, env: dict[str, str]):
    return subprocess.run(
        [sys.executable, "-m", module, *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=600
    )


def listing(cwd: Path, env: dict[str, str]) -> tuple[dict, subprocess.CompletedProcess]:
    result = run("dflow.plugins", "--json", cwd=cwd, env=env)
    return json.loads(result.stdout), result


def by_name(info: dict, name: str) -> dict:
    return next(p for p in info["plugins"] if p["name"] == name)


def write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(textwrap.dedent(text).lstrip())
    return path


def readme_files(base: Path) -> list[Path]:
    """Every code block of the plugin walkthrough that names its file (`# mycells/<file>` among its
    leading comments), written under base word for word, as a user copies it."""
    written = []
    for block in re.findall(r"```(?:python|yaml)\n(.*?)```", PLUGIN_GUIDE.read_text(), flags=re.S):
        match = re.match(r"(?:#.*\n)*?# (mycells/\S+)\n", block)
        if match:
            written.append(write(base / match.group(1), block))
    return written


# a plugin module: the contract tests' correct cell, registered under a name
RNN_CELL = (
    "import torch\nfrom torch import nn\n\nfrom dflow.cells.base import RecurrentCell, zeros_state\n"
    'from dflow.registry import CELLS\n\n\n@CELLS.register("{name}")\n' + inspect.getsource(RNN)
)


def rnn_cell(name: str) -> str:
    return RNN_CELL.replace("{name}", name)


def cell_config(name: str, registered: str | None = None) -> str:
    return f"# @package model.cell\nname: {registered or name}\n"


# --- the plugin walkthrough (docs/plugins.md), in a folder outside the project ---------------------


@pytest.fixture(scope="module")
def walkthrough(tmp_path_factory):
    """The walkthrough's cell plugin written to a folder outside the project, trained in a sweep
    beside the repository's example plugin (found in plugins/), as the walkthrough's commands run it."""
    base = tmp_path_factory.mktemp("walkthrough")
    files = readme_files(base)
    assert {p.relative_to(base).as_posix() for p in files} == {
        "mycells/convrnn.py",
        "mycells/conf/cell/convrnn.yaml",
        "mycells/test_convrnn.py",
    }
    env = with_plugins(base / "mycells")
    sweep = run(
        "dflow.train", "-m", "cell=convrnn,convgru", *WALKTHROUGH, *paths_under(base), "trainer.max_epochs=1",
        cwd=base, env=env,
    )  # fmt: skip
    assert sweep.returncode == 0, sweep.stdout[-2000:] + sweep.stderr[-3000:]
    return base, env, sweep


def sweep_runs(base: Path) -> dict[str, Path]:
    """cell name -> run folder of the sweep."""
    runs = {}
    for config in (base / "logs" / "train" / "multiruns").glob("*/*/.hydra/config.yaml"):
        name = re.search(r"cell:\n\s+name: (\S+)", config.read_text()).group(1)
        runs[name] = config.parent.parent
    return runs


def test_walkthrough_cells_train_through_hydra(walkthrough):
    """Both plugin cells are selectable options and really are the cells that trained."""
    base, _, _ = walkthrough
    runs = sweep_runs(base)
    assert set(runs) == {"convrnn", "convgru"}
    import torch

    for name, weight in (("convrnn", "net.flows.0.cells.0.u.weight"), ("convgru", "net.flows.0.cells.0.u_zr.weight")):
        (ckpt,) = (runs[name] / "checkpoints").glob("last.ckpt")
        state = torch.load(ckpt, weights_only=True)["state_dict"]
        assert weight in state, (name, sorted(state)[:6])
        assert (runs[name] / "metrics.json").is_file()
    # ConvGRU's U_z, U_r: n -> 2n channels at D-Flow_small's first width (20)
    state = torch.load(runs["convgru"] / "checkpoints" / "last.ckpt", weights_only=True)["state_dict"]
    assert tuple(state["net.flows.0.cells.0.u_zr.weight"].shape) == (40, 20, 3, 3)


def test_walkthrough_cell_shows_in_the_listing_and_passes_the_check(walkthrough):
    base, env, _ = walkthrough
    result = run("dflow.plugins", "--check", cwd=base, env=env)
    assert result.returncode == 0, result.stdout + result.stderr
    out = result.stdout
    assert re.search(rf"convrnn\s+local plugin {re.escape(str(base / 'mycells'))}\s+contract: ok", out), out
    assert re.search(rf"convgru\s+local plugin {re.escape(str(EXAMPLE_PLUGIN))}\s+contract: ok", out), out
    for cell in ("convmgu", "convlstm", "conv3d", "convmgu_block"):
        assert re.search(rf"{cell}\s+built-in\s+contract: ok", out), cell
    assert "configs:   cell=convrnn" in out and "configs:   cell=convgru" in out
    help_text = run("dflow.train", "--help", cwd=base, env=env).stdout
    assert re.search(r"^cell: .*convgru.*convrnn", help_text, flags=re.M), help_text


def test_walkthrough_test_file_runs_under_pytest(walkthrough):
    base, env, _ = walkthrough
    result = run("pytest", "-q", "-p", "no:cacheprovider", str(base / "mycells" / "test_convrnn.py"), cwd=base, env=env)
    assert result.returncode == 0 and "1 passed" in result.stdout, result.stdout[-2000:]


def test_a_plugin_checkpoint_evaluates_with_the_plugin_and_says_what_is_missing_without(walkthrough):
    base, env, _ = walkthrough
    ckpt = sweep_runs(base)["convrnn"] / "checkpoints" / "last.ckpt"
    args = [f"ckpt_path={ckpt}", "debug=smoke", *paths_under(base), f"hydra.run.dir={base / 'eval'}"]
    ok = run("dflow.eval", *args, cwd=base, env=env)
    assert ok.returncode == 0, ok.stderr[-3000:]
    (scores,) = json.loads(ok.stdout.strip().splitlines()[-1])["models"].values()
    assert 0 <= scores["dice"] <= 1 and scores["checkpoint"] == str(ckpt)
    missing = run("dflow.eval", *args, cwd=base, env=with_plugins())
    assert missing.returncode != 0
    last = missing.stderr.strip().splitlines()[-1]
    assert last.startswith("dflow.eval: ") and "unknown cell 'convrnn'" in last and str(ckpt) in last, last


# --- the entry-point route ----------------------------------------------------------------------


def fake_distribution(site: Path, dist: str, version: str, entry_points: str) -> None:
    """An installed distribution as importlib.metadata finds one: a dist-info folder on sys.path."""
    info = site / f"{dist.replace('-', '_')}-{version}.dist-info"
    write(info / "METADATA", f"Metadata-Version: 2.1\nName: {dist}\nVersion: {version}\n")
    write(info / "entry_points.txt", entry_points)


def test_installed_package_trains_through_its_entry_points(tmp_path):
    """A package on sys.path with a dflow.cells entry point (the class, no decorator) and a
    dflow.configs one: its cell trains with cell=<name>, and the listing names package and version."""
    site = tmp_path / "site"
    write(site / "epcell" / "__init__.py", RNN_CELL.replace('@CELLS.register("{name}")\n', ""))
    write(site / "epcell" / "configs" / "cell" / "epcell.yaml", cell_config("epcell"))
    fake_distribution(
        site, "dflow-epcell", "2.3.1",
        "[dflow.cells]\nepcell = epcell:RNN\n\n[dflow.configs]\nepcell = epcell.configs\n",
    )  # fmt: skip
    env = with_plugins(PYTHONPATH=str(site))
    info, _ = listing(tmp_path, env)
    assert info["registered"]["cells"]["epcell"] == "package dflow-epcell 2.3.1"
    plugin = by_name(info, "dflow-epcell")
    assert plugin["route"] == "package" and plugin["status"] == "loaded" and plugin["location"] == str(site)
    assert plugin["items"] == ["cell epcell"] and plugin["configs"] == ["cell=epcell"]
    result = run("dflow.train", "cell=epcell", *SMOKE, *paths_under(tmp_path), cwd=tmp_path, env=env)
    assert result.returncode == 0, result.stderr[-3000:]
    (config,) = (tmp_path / "logs" / "train" / "runs").glob("*/.hydra/config.yaml")
    assert "name: epcell" in config.read_text()


@pytest.mark.skipif(sys.version_info < (3, 11), reason="tomllib")
def test_example_plugin_installs_as_a_package(tmp_path):
    """pip builds and installs plugins/convgru: its entry points then come from the installed
    package, the plugins/ folder copy is skipped, and cell=convgru composes from the installed config."""
    site = tmp_path / "site"
    install = ["install", "-q", "--no-deps", "--no-build-isolation", "--target", str(site), str(EXAMPLE_PLUGIN)]
    pip = subprocess.run([sys.executable, "-m", "pip", *install], capture_output=True, text=True, timeout=600)
    assert pip.returncode == 0, pip.stderr[-2000:]
    env = with_plugins(PYTHONPATH=str(site))
    info, _ = listing(tmp_path, env)
    assert info["registered"]["cells"]["convgru"] == "package dflow-convgru 0.1.0"
    installed = [p for p in info["plugins"] if p["name"] == "dflow-convgru"]
    assert [p["status"] for p in installed] == ["loaded", "skipped"]
    assert installed[0]["config_dir"] == str(site / "dflow_convgru" / "conf")
    assert "installed" in installed[1]["error"]
    job = run("dflow.train", "cell=convgru", *SMOKE, "--cfg", "job", cwd=tmp_path, env=env)
    assert job.returncode == 0 and "name: convgru" in job.stdout, job.stderr[-2000:]


# --- in process: compose and the contract ---------------------------------------------------------


def test_plugin_configs_compose_through_hydras_api(compose_config):
    cfg = compose_config(["cell=convgru", "model=dflow_small"])
    assert cfg.model.cell.name == "convgru"
    from dflow.models import build_model
    from dflow.plugins import load_plugins

    model = build_model(**{k: v for k, v in cfg.model.items()})
    assert type(model.flows[0].cells[0]).__name__ == "ConvGRU"
    (example,) = [p for p in load_plugins() if p.name == "dflow-convgru"]
    assert example.route == "local" and Path(example.location) == EXAMPLE_PLUGIN
    assert example.items == [("cell", "convgru")]


@pytest.mark.parametrize(
    "text",
    [
        "# @package model.cell\n# mycells/conf/cell/probe.yaml\nname: probe\n",
        "\n# @package model.cell\nname: probe\n",
        "# mycells/conf/cell/probe.yaml\n# @package model.cell\nname: probe\n",
        "# @packages model.cell\nname: probe\n",
    ],
)
def test_a_cell_config_is_accepted_exactly_when_hydra_puts_its_keys_under_model_cell(tmp_path, text):
    """The header check reads a config's `# @package` line where Hydra does: a plain comment above
    it hides it from Hydra, so the check must refuse that file rather than pass it on."""
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    from dflow.plugins import Plugin
    from dflow.plugins.configs import check_configs

    conf = tmp_path / "conf"
    (conf / "cell").mkdir(parents=True)
    (conf / "cell" / "probe.yaml").write_text(text)
    (tmp_path / "primary.yaml").write_text("defaults:\n  - cell: probe\n")
    GlobalHydra.instance().clear()
    try:
        with initialize_config_dir(version_base="1.3", config_dir=str(tmp_path)):
            composed = compose("primary", overrides=[f"hydra.searchpath=[file://{conf}]"])
    finally:
        GlobalHydra.instance().clear()
    placed = composed.get("model", {}).get("cell", {}).get("name") == "probe"
    problem = check_configs(Plugin(name="probe", route="local", location=str(tmp_path), config_dir=conf), {})
    assert (problem is None) == placed, (placed, problem)
    if problem is not None:
        assert str(conf / "cell" / "probe.yaml") in problem and "first line" in problem, problem


# --- failures -----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def broken(tmp_path_factory):
    """Plugin folders each broken in one way, one working one, and a path that does not exist."""
    base = tmp_path_factory.mktemp("broken")
    write(base / "importfail" / "importfail.py", "import helper_that_is_not_installed\n")
    write(base / "importfail" / "conf" / "cell" / "importfail.yaml", cell_config("importfail"))
    # registers one good cell, then takes a built-in's name: the good one must be rolled back too
    write(base / "clash" / "clash.py", rnn_cell("clash_first") + rnn_cell("convmgu"))
    write(base / "clash" / "conf" / "cell" / "clashcell.yaml", cell_config("clashcell", registered="convmgu"))
    write(base / "good" / "goodcell.py", rnn_cell("goodcell"))
    write(base / "good" / "conf" / "cell" / "goodcell.yaml", cell_config("goodcell"))
    write(base / "good" / "conf" / "cell" / "typo.yaml", cell_config("typo", registered="goodcel"))
    write(base / "twin" / "twincell.py", rnn_cell("twincell"))
    write(base / "twin" / "conf" / "cell" / "goodcell.yaml", cell_config("goodcell"))
    write(base / "noheader" / "nohead.py", rnn_cell("nohead"))
    write(base / "noheader" / "conf" / "cell" / "nohead.yaml", "name: nohead\n")
    write(base / "badyaml" / "conf" / "loss" / "weird.yaml", "name: [unclosed\n")
    write(base / "taken" / "yaml.py", "raise RuntimeError('never imported')\n")
    # a colour space that is not a ColourSpace, and the model config that names it
    write(
        base / "badcolour" / "badcolour.py", "from dflow.registry import COLOURS\n\nCOLOURS.register('bgr', object)\n"
    )
    write(base / "badcolour" / "conf" / "model" / "bgr_model.yaml", "name: dflow\ncolours: [rgb, bgr]\n")
    folders = [base / n for n in ("importfail", "clash", "good", "twin", "noheader", "badyaml", "taken", "badcolour")]
    env = with_plugins(*folders, base / "does_not_exist")
    info, result = listing(base, env)
    return base, env, info, result


def test_listing_fails_and_reports_every_broken_plugin(broken):
    base, _, info, result = broken
    assert result.returncode == 1
    assert "failed to load" in result.stderr
    broken_ones = ("importfail", "clash", "twin", "noheader", "badyaml", "taken", "does_not_exist")
    for name in broken_ones:
        plugin = by_name(info, name)
        assert plugin["status"] == "failed" and plugin["route"] == "local", name
        assert plugin["location"] == str(base / name) and plugin["error"], name
    good = by_name(info, "good")
    assert good["status"] == "loaded" and good["items"] == ["cell goodcell"]
    assert good["configs"] == ["cell=goodcell", "cell=typo"]
    assert info["registered"]["cells"]["goodcell"] == f"local plugin {base / 'good'}"


def test_import_failure_names_the_error_and_the_file(broken):
    base, _, info, _ = broken
    error = by_name(info, "importfail")["error"]
    assert "ModuleNotFoundError" in error and "helper_that_is_not_installed" in error
    assert str(base / "importfail" / "importfail.py") in error and "--traceback" in error


def test_name_clash_is_refused_and_rolled_back(broken):
    _, _, info, _ = broken
    error = by_name(info, "clash")["error"]
    assert "cell 'convmgu'" in error and "built-in" in error and "another name" in error
    assert info["registered"]["cells"]["convmgu"] == "built-in"
    assert "clash_first" not in info["registered"]["cells"]  # registered before the clash: undone
    assert by_name(info, "clash")["items"] == []


def test_config_clash_no_header_bad_yaml_and_taken_module_names(broken):
    base, _, info, _ = broken
    twin = by_name(info, "twin")["error"]
    assert "cell=goodcell" in twin and "plugin good" in twin and "rename" in twin
    assert "twincell" not in info["registered"]["cells"]
    nohead = by_name(info, "noheader")["error"]
    assert "# @package model.cell" in nohead and str(base / "noheader" / "conf" / "cell" / "nohead.yaml") in nohead
    assert "not valid YAML" in by_name(info, "badyaml")["error"]
    taken = by_name(info, "taken")["error"]
    assert "'yaml' is already taken" in taken and "rename" in taken
    assert "DFLOW_PLUGIN_PATH" in by_name(info, "does_not_exist")["error"]


def test_a_config_its_plugin_check_refuses_is_explained_by_training_as_the_check_explains_it(broken):
    """A misplaced `# @package` line keeps the plugin's configs off Hydra's path: choosing one says
    the check's own reason (the file and the fix) in one line, as `dflow.plugins` lists it."""
    base, env, info, _ = broken
    result = run("dflow.train", "cell=nohead", *SMOKE, *paths_under(base), cwd=base, env=env)
    assert result.returncode == 2, result.stderr[-3000:]
    (line,) = result.stderr.strip().splitlines()
    assert (
        line.startswith("dflow.train: cell=nohead: no such cell config") and by_name(info, "noheader")["error"] in line
    )


def test_broken_plugins_leave_other_commands_working(broken):
    """The working plugin still trains beside the broken ones; each broken one warns in one line."""
    base, env, _, _ = broken
    result = run("dflow.train", "cell=goodcell", *SMOKE, *paths_under(base), cwd=base, env=env)
    assert result.returncode == 0, result.stderr[-3000:]
    warnings = [line for line in result.stderr.splitlines() if "failed to load" in line]
    assert sum(line.startswith("dflow plugin importfail ") for line in warnings) == 1, result.stderr[-3000:]


def test_config_of_a_plugin_that_failed_says_why(broken):
    base, env, _, _ = broken
    result = run("dflow.train", "cell=importfail", *SMOKE, *paths_under(base / "failing"), cwd=base, env=env)
    assert result.returncode != 0
    last = result.stderr.strip().splitlines()[-1]
    assert last.startswith("dflow.train: cell 'importfail' is not registered"), last
    assert str(base / "importfail" / "conf" / "cell" / "importfail.yaml") in last
    assert "plugin importfail" in last and "ModuleNotFoundError" in last
    assert "Traceback" not in result.stderr
    assert [line for line in result.stderr.splitlines() if "importfail" in line] == [last]  # said once
    assert not list((base / "failing").rglob("*.ckpt"))  # it stopped before any work


def test_a_model_config_naming_a_refused_colour_space_is_named_with_the_reason(broken):
    """A colour space is named by a model config: its line names that file and the plugin's reason,
    as a cell's names its config (it named the plugin only)."""
    base, env, info, _ = broken
    smoke = [o for o in SMOKE if not o.startswith("model=")]
    result = run("dflow.train", "model=bgr_model", *smoke, *paths_under(base / "colouring"), cwd=base, env=env)
    assert result.returncode != 0
    last = result.stderr.strip().splitlines()[-1]
    assert last.startswith("dflow.train: colour 'bgr' is not registered; config model=bgr_model"), last
    assert str(base / "badcolour" / "conf" / "model" / "bgr_model.yaml") in last
    assert "plugin badcolour" in last and by_name(info, "badcolour")["error"] in last
    assert "Traceback" not in result.stderr and not (base / "colouring" / "logs").exists()


def test_config_of_a_refused_plugin_naming_a_built_in_is_refused_not_run_as_the_built_in(broken):
    base, env, info, _ = broken
    result = run("dflow.train", "cell=clashcell", *SMOKE, *paths_under(base / "clashing"), cwd=base, env=env)
    assert result.returncode == 2, result.stderr[-3000:]
    last = result.stderr.strip().splitlines()[-1]
    assert last.startswith("dflow.train: config cell=clashcell comes from plugin clash"), last
    assert str(base / "clash" / "conf" / "cell" / "clashcell.yaml") in last and by_name(info, "clash")["error"] in last
    assert "Traceback" not in result.stderr and not (base / "clashing" / "logs").exists()  # no run


def test_config_naming_a_missing_item_says_what_the_plugin_registers(broken):
    base, env, _, _ = broken
    result = run("dflow.train", "cell=typo", *SMOKE, *paths_under(base), cwd=base, env=env)
    assert result.returncode != 0
    last = result.stderr.strip().splitlines()[-1]
    assert "cell 'goodcel' is not registered" in last and "config cell=typo" in last
    assert "registers cell goodcell" in last and str(base / "good" / "conf" / "cell" / "typo.yaml") in last


def test_unknown_name_without_a_config_lists_the_known_ones(broken):
    base, env, _, _ = broken
    result = run("dflow.train", "model.cell.name=convmgx", *SMOKE, *paths_under(base), cwd=base, env=env)
    last = result.stderr.strip().splitlines()[-1]
    assert result.returncode != 0 and "unknown cell 'convmgx'" in last and "Did you mean 'convmgu'" in last
    assert "goodcell" in last and "importfail" in last  # known plugin cells, and the plugins that failed


# --- other kinds: a flow composition, a colour space and a loss ---------------------------------

EXTRAS = {
    "extras/__init__.py": """
        import torch
        import torch.nn.functional as F
        from torch import nn

        from dflow.colour import ColourSpace
        from dflow.models.dflow import DFlow
        from dflow.registry import COLOURS, LOSSES, MODELS


        @COLOURS.register("red_green")
        class RedGreen(ColourSpace):
            channels = 1

            def forward(self, rgb):
                return rgb[..., 0:1, :, :] - rgb[..., 1:2, :, :]


        @LOSSES.register("l1_prob")
        class L1Prob(nn.Module):
            def __init__(self, from_logits=True, reduction="mean"):
                super().__init__()
                self.from_logits, self.reduction = from_logits, reduction

            def forward(self, pred, target):
                p = torch.sigmoid(pred) if self.from_logits else pred
                return F.l1_loss(p, target.to(p.dtype), reduction=self.reduction)


        @MODELS.register("dflow_max")
        class DFlowMax(DFlow):
            \"\"\"Flows combined by their element-wise maximum instead of their sum.\"\"\"

            def encode(self, x, state=None):
                outs = [flow(x, None if state is None else state[i]) for i, flow in enumerate(self.flows)]
                return torch.stack([f for f, _ in outs]).amax(0), tuple(s for _, s in outs)
    """,
    "conf/model/dflow_max.yaml": "name: dflow_max\ncolours: [rgb, red_green]\nhidden_channels: [8, 8]\n",
    "conf/loss/l1_prob.yaml": "name: l1_prob\nfrom_logits: true\nreduction: mean\n",
}


def test_a_flow_composition_colour_space_and_loss_from_a_plugin_train(tmp_path):
    for name, text in EXTRAS.items():
        write(tmp_path / "extras_plugin" / name, text)
    env = with_plugins(tmp_path / "extras_plugin")
    info, _ = listing(tmp_path, env)
    origin = f"local plugin {tmp_path / 'extras_plugin'}"
    registered = info["registered"]
    assert registered["models"]["dflow_max"] == registered["colours"]["red_green"] == origin
    assert registered["losses"]["l1_prob"] == origin
    assert by_name(info, "extras_plugin")["configs"] == ["loss=l1_prob", "model=dflow_max"]
    overrides = ["model=dflow_max", "loss=l1_prob", "debug=smoke", "test=false", "logger=csv", *LIMITS]
    overrides += ["callbacks.profiler=null", *paths_under(tmp_path)]
    result = run("dflow.train", *overrides, cwd=tmp_path, env=env)
    assert result.returncode == 0, result.stderr[-3000:]
    import torch

    (ckpt,) = (tmp_path / "logs" / "train" / "runs").glob("*/checkpoints/last.ckpt")
    saved = torch.load(ckpt, weights_only=True)
    assert saved["hyper_parameters"]["model"]["name"] == "dflow_max"
    assert saved["hyper_parameters"]["loss"]["name"] == "l1_prob"
    # the second flow's first cell reads the one red-green channel
    assert saved["state_dict"]["net.flows.1.cells.0.input_conv.weight"].shape[1] == 1
