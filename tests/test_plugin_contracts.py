"""The declared contracts: every registered model and data set keeps its base class's contract,
a plugin that does not is refused by name, and every command reports a user error one way."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from dflow.colour import ColourSpace
from dflow.data.clips import ClipDataset
from dflow.errors import USER_ERROR_EXIT, ConfigError, DataError, user_errors
from dflow.models import DFlow, RecurrentModel, SegmentationModel
from dflow.plugins import Plugin, PluginError
from dflow.plugins.loading import _check_kinds
from dflow.registry import COLOURS, DATASETS, MODELS, REGISTRIES


def test_every_registered_model_and_data_set_declares_its_contract():
    models = {name: MODELS.get(name) for name in MODELS.names()}
    assert all(isinstance(m, type) and issubclass(m, SegmentationModel) for m in models.values()), models
    # what the commands read: recurrent models stream, eval-only ones are not trained, and the
    # model whose batch norm pools to 1x1 trains on two clips per process at least
    assert {n for n, m in models.items() if m.recurrent} == {
        n for n, m in models.items() if issubclass(m, RecurrentModel)
    }
    assert models["dflow"].recurrent and not models["fastscnn"].recurrent
    assert not models["adaptive_mean"].trainable and models["dflow"].trainable
    assert models["fastscnn"].min_train_batch == 2 and models["dflow"].min_train_batch == 1
    datasets = [DATASETS.get(name) for name in DATASETS.names()]
    assert datasets and all(issubclass(d, ClipDataset) for d in datasets)


def refused(kind: str, obj: object) -> str:
    """The PluginError a plugin registering `obj` as a `kind` gets (its registration undone)."""
    registry = {r.kind: r for r in REGISTRIES}[kind]
    snapshot = registry.snapshot()
    try:
        registry.register("contract_probe", obj, origin="local plugin probe")
        plugin = Plugin(name="probe", route="local", location="probe", items=[(kind, "contract_probe")])
        with pytest.raises(PluginError) as caught:
            _check_kinds(plugin)
        return str(caught.value)
    finally:
        registry.restore(snapshot)


def test_a_plugin_model_without_the_contract_is_refused():
    class PlainModule(nn.Module):
        def forward(self, clip):
            return clip[:, -1, :1]

    def builder(**kwargs):
        return PlainModule()

    for obj in (PlainModule, builder):
        message = refused("model", obj)
        assert "model 'contract_probe'" in message and "dflow.models.SegmentationModel" in message


def test_a_plugin_cell_that_is_not_a_recurrent_cell_class_is_refused():
    """docs/plugins.md: a cell subclasses RecurrentCell (its step, state and contract check); a
    plain module or a function that builds a cell is refused, as a model's builder is."""

    class PlainCell(nn.Module):
        def forward(self, x, state=None):
            return x, state

    def builder(**kwargs):
        return PlainCell()

    for obj in (PlainCell, builder):
        message = refused("cell", obj)
        assert "cell 'contract_probe'" in message and "subclasses dflow.cells.RecurrentCell" in message


def test_a_plugin_data_set_without_the_contract_is_refused():
    class Frames(torch.utils.data.Dataset):
        pass

    message = refused("dataset", Frames)
    assert "data set 'contract_probe'" in message and "dflow.data.clips.ClipDataset" in message


def test_a_plugin_colour_space_that_is_not_a_colour_space_class_is_refused():
    """A colour space subclasses ColourSpace, whose `channels` the model's first layer reads: a plain
    module was loaded, then stopped training with an AttributeError."""

    class BGR(nn.Module):
        def forward(self, rgb):
            return rgb.flip(-3)

    snapshot = COLOURS.snapshot()
    try:  # the training side: a D-Flow sizes its first layer by its colour's channels
        COLOURS.register("contract_probe", BGR, origin="local plugin probe")
        with pytest.raises(AttributeError, match="channels"):
            DFlow(colours=("contract_probe",), hidden_channels=(4,))
    finally:
        COLOURS.restore(snapshot)
    for obj in (BGR, lambda: BGR()):
        message = refused("colour", obj)
        assert "colour 'contract_probe'" in message and "subclasses dflow.colour.ColourSpace" in message
    assert all(issubclass(COLOURS.get(name), ColourSpace) for name in COLOURS.names())


def test_a_state_of_another_model_is_refused_not_cut():
    """A two-flow model given a one-flow state says so, rather than silently using part of it."""
    net = DFlow(colours=("rgb", "yuv"), hidden_channels=(4,)).eval()
    frame = torch.rand(1, 3, 8, 8)
    _, state = net.step(frame)
    with pytest.raises(ValueError, match=r"the state holds 1 flow state\(s\) and this model has 2 flows"):
        net.step(frame, state[:1])


def test_a_user_error_ends_a_command_in_one_line_with_exit_code_2(capsys):
    with pytest.raises(SystemExit) as stop:
        with user_errors("data stats"):
            raise DataError("frames/0001.png cannot be decoded;\nreplace it")
    line = "dflow.data stats: frames/0001.png cannot be decoded; replace it"
    assert stop.value.code == USER_ERROR_EXIT == 2 and str(stop.value) == line
    assert capsys.readouterr().err == line + "\n"


def test_any_other_error_keeps_its_traceback():
    with pytest.raises(KeyError, match="a bug"):
        with user_errors("train"):
            raise KeyError("a bug")


def test_a_recurrent_model_with_init_state_and_step_alone_keeps_the_contract():
    """forward is the last frame of forward_clip, which steps from zeros: a stepping loop written here."""
    from dflow.cells import ConvMGU

    class OneFlow(RecurrentModel):
        def __init__(self):
            super().__init__()
            self.cell, self.head = ConvMGU(3, 4, 3), nn.Conv2d(4, 1, 1)

        def init_state(self, batch_size, height, width, *, device=None, dtype=None):
            return self.cell.init_state(batch_size, height, width, device=device, dtype=dtype)

        def step(self, x_t, state=None):
            h, state = self.cell.step(x_t, self.state_or_zeros(state, x_t))
            return self.head(h), state

    class NoStep(OneFlow):
        step = RecurrentModel.step

    # the training config check runs each; one without step is refused before training, not waved through
    from dflow.training.validate import check_input_size

    snapshot = MODELS.snapshot()
    try:
        for name, cls in (("probe_oneflow", OneFlow), ("probe_nostep", NoStep)):
            MODELS.register(name, cls, origin="local plugin probe")
        check_input_size({"name": "probe_oneflow"}, {"width": 10, "height": 8, "clip_len": 2})
        with pytest.raises(ConfigError, match=r"model=probe_nostep cannot run a clip: step\(\) is not implemented"):
            check_input_size({"name": "probe_nostep"}, {"width": 10, "height": 8, "clip_len": 2})
    finally:
        MODELS.restore(snapshot)
    torch.manual_seed(0)
    model, clip = OneFlow().eval(), torch.rand(2, 3, 3, 8, 10)
    state, by_hand = model.init_state(2, 8, 10), []
    for x_t in clip.unbind(1):
        logits, state = model.step(x_t, state)
        by_hand.append(logits)
    with torch.no_grad():
        torch.testing.assert_close(model.forward_clip(clip)[0], torch.stack(by_hand, 1))
        torch.testing.assert_close(model(clip), by_hand[-1])
