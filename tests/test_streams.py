"""Training on every frame and stream batches (truncated backpropagation through time): slots
that continue their sequences, the state carried and reset at sequence starts, the loss on the
frames after the warm-up, and DDP's shares of the slots."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from dflow.data.clips import ClipDataset, DecodedSequence
from dflow.data.streams import StreamBatchSampler
from dflow.errors import DataError
from dflow.models.resolution import random_windows
from dflow.training.task import SegmentationTask

MODEL = {"name": "dflow", "colours": ["rgb"], "hidden_channels": [3]}
LOSS = {"name": "bce"}
OPTIM = {"name": "adam", "lr": 0.01}


def clips_of(lengths: list[int], clip_len: int) -> list[tuple[int, int]]:
    """The (sequence, end) list a data set builds with clip_stride = clip_len."""
    return [(s, end) for s, n in enumerate(lengths) for end in range(clip_len - 1, n, clip_len)]


def test_each_slot_continues_its_sequence_until_a_flagged_start():
    lengths, clip_len = [9, 21, 5, 13, 30, 4, 17], 4
    clips = clips_of(lengths, clip_len)
    sampler = StreamBatchSampler(clips, batch_size=3, seed=1)
    for epoch in range(4):
        sampler.set_epoch(epoch)
        batches = list(sampler)
        assert len(batches) == len(sampler) == len(clips) // 3  # every epoch as long as the first
        for slot in range(3):
            items = [batch[slot] for batch in batches]
            assert items[0][2]  # an epoch starts each slot on a new sequence
            for (a, seed_a, _), (b, seed_b, start_b) in zip(items, items[1:], strict=False):
                (seq_a, end_a), (seq_b, end_b) = clips[a], clips[b]
                if start_b:  # a new sequence (or a new pass): its first clip, its own augmentation
                    assert end_b == clip_len - 1
                else:  # the next clip of the same sequence, the same augmentation draw
                    assert (seq_b, end_b) == (seq_a, end_a + clip_len) and seed_b == seed_a
    # almost every clip is used in an epoch: only the remainder of one batch, plus what the
    # longest slot holds beyond the others, waits for another epoch
    sampler.set_epoch(0)
    used = {item[0] for batch in sampler for item in batch}
    assert len(used) >= len(clips) - max(n // clip_len for n in lengths) - 3


def test_the_order_is_seeded_by_seed_and_epoch_alone():
    clips = clips_of([9, 21, 5, 13, 30, 4, 17, 8], 4)
    a, b = StreamBatchSampler(clips, 2, seed=5), StreamBatchSampler(clips, 2, seed=5)
    a.set_epoch(3)
    b.set_epoch(3)
    assert list(a) == list(b)
    b.set_epoch(4)
    assert list(a) != list(b)  # reshuffled every epoch


@pytest.mark.parametrize("world_size", [2, 4])
def test_processes_take_slots_that_make_up_the_one_process_batches(world_size):
    clips = clips_of([9, 21, 5, 13, 30, 4, 17, 8, 26], 4)
    one = StreamBatchSampler(clips, 4, seed=2)
    one.set_epoch(1)
    whole = list(one)
    shares = []
    for rank in range(world_size):
        sampler = StreamBatchSampler(clips, 4, seed=2, rank=rank, world_size=world_size)
        sampler.set_epoch(1)
        shares.append(list(sampler))
        assert len(shares[-1]) == len(whole)
    for k, batch in enumerate(whole):
        together = [None] * 4
        for rank, share in enumerate(shares):
            together[rank::world_size] = share[k]
        assert together == batch


def test_a_resumed_epoch_skips_the_batches_done():
    clips = clips_of([9, 21, 5, 13, 30], 4)
    sampler = StreamBatchSampler(clips, 2, seed=0)
    sampler.set_epoch(2)
    whole = list(sampler)
    sampler.resume_at = (2, 3)
    assert list(sampler) == whole[3:]
    assert list(sampler) == whole  # only the epoch it was written in


def test_too_few_clips_for_one_batch_are_refused():
    with pytest.raises(Exception, match="fewer than the 8 stream slots"):
        StreamBatchSampler(clips_of([9, 5], 4), 8)


class Frames(ClipDataset):
    """A data set over given arrays, the contract's minimum."""

    def __init__(self, sequences, clip_len, clip_stride, augment=False):
        super().__init__(clip_len, clip_stride, augment)
        for s in sequences:
            self.add_sequence(s)


def sequences(lengths, height=6, width=8, seed=0):
    rng = np.random.default_rng(seed)
    return [
        DecodedSequence(
            f"s{i}", rng.integers(0, 255, (n, height, width, 3), dtype=np.uint8), rng.random((n, height, width)) < 0.5
        )
        for i, n in enumerate(lengths)
    ]


def test_stream_items_carry_every_mask_and_one_augmentation_per_pass():
    data = Frames(sequences([12]), clip_len=4, clip_stride=4, augment={"hflip": 1.0, "scale": [1.0, 1.0]})
    data.clip_masks = "every"
    clip, mask, info = data[(1, 99, False)]
    assert clip.shape == (4, 3, 6, 8) and mask.shape == (4, 1, 6, 8)
    assert info == {"start": False, "first": 4}
    # the masks are frames 4..7's, flipped like the frames (hflip 1.0)
    expected = torch.from_numpy(data.sequences[0].masks[4:8].astype(np.float32)).flip(-1)
    torch.testing.assert_close(mask[:, 0], expected)
    _, _, first = data[(0, 99, True)]
    assert first["start"] and first["first"] == 0
    # one draw seed, one augmentation for a whole pass: a coin-flip hflip falls the same way for
    # consecutive clips, and both ways over seeds
    coin = Frames(sequences([12]), 4, 4, augment=FLIP_ONLY)
    plain = Frames(sequences([12]), 4, 4)
    flips = set()
    for seed in range(16):
        flipped = [torch.allclose(coin[(i, seed, i == 0)][0], plain[i][0].flip(-1), atol=1e-5) for i in (0, 1, 2)]
        assert len(set(flipped)) == 1, (seed, flipped)
        flips.add(flipped[0])
    assert flips == {True, False}


FLIP_ONLY = {"hflip": 0.5, "scale": [1.0, 1.0], "brightness": 0, "contrast": 0, "gamma": [1.0, 1.0]}
FLIP_ONLY["colour_temperature"] = 0


def stream_batch(frames: torch.Tensor, masks: torch.Tensor, k: int, clip_len: int, starts: list[bool]):
    """Batch k of stream slots that each run through their own sequence of frames."""
    clip = frames[:, k * clip_len : (k + 1) * clip_len]
    mask = masks[:, k * clip_len : (k + 1) * clip_len]
    info = {"start": torch.tensor(starts), "first": torch.full((frames.shape[0],), k * clip_len)}
    return clip, mask, info


def test_the_carried_state_continues_the_sequence_and_resets_at_a_start():
    """Oracle: the model run over each whole sequence at once. Batch 2's logits continue batch
    1's state, so they equal the whole run's frames 3..5; a slot flagged as a start equals a
    fresh run of its clip."""
    torch.manual_seed(0)
    task = SegmentationTask(MODEL, LOSS, OPTIM, supervise="every")
    frames, masks = torch.rand(2, 6, 3, 5, 7), (torch.rand(2, 6, 1, 5, 7) > 0.5).float()
    whole, _ = task.net.forward_clip(frames)
    with torch.no_grad():
        first, _, _ = task._train_logits(stream_batch(frames, masks, 0, 3, [True, True]))
        second, _, _ = task._train_logits(stream_batch(frames, masks, 1, 3, [False, True]))
    torch.testing.assert_close(first, whole[:, :3])
    torch.testing.assert_close(second[0], whole[0, 3:])  # carried over
    fresh, _ = task.net.forward_clip(frames[1:, 3:])
    torch.testing.assert_close(second[1], fresh[0])  # reset
    assert not torch.allclose(second[1], whole[1, 3:])  # and the reset made a difference


def test_the_loss_covers_every_frame_after_the_warm_up():
    torch.manual_seed(1)
    clip, masks = torch.rand(2, 4, 3, 5, 7), (torch.rand(2, 4, 1, 5, 7) > 0.5).float()
    for warmup in (0, 2):
        task = SegmentationTask(MODEL, LOSS, OPTIM, supervise="every", warmup=warmup)
        task.log = lambda *a, **k: None  # no trainer to log to
        loss = task.training_step((clip, masks), 0)
        logits, _ = task.net.forward_clip(clip)
        expected = F.binary_cross_entropy_with_logits(logits[:, warmup:], masks[:, warmup:])
        torch.testing.assert_close(loss, expected)
    last = SegmentationTask(MODEL, LOSS, OPTIM, supervise="last")
    last.log = lambda *a, **k: None
    torch.testing.assert_close(
        last.training_step((clip, masks[:, -1]), 0),
        F.binary_cross_entropy_with_logits(last(clip), masks[:, -1]),
    )


def test_a_stream_warm_up_counts_from_the_sequence_start():
    """Batch 2 of a 2-frame warm-up over 3-frame clips: the slot that continues is supervised on
    all 3 frames, the one that starts a sequence on its last frame only."""
    task = SegmentationTask(MODEL, LOSS, OPTIM, supervise="every", warmup=2)
    frames, masks = torch.rand(2, 6, 3, 5, 7), torch.ones(2, 6, 1, 5, 7)
    clip, mask, info = stream_batch(frames, masks, 1, 3, [False, True])
    info["first"] = torch.tensor([3, 0])
    with torch.no_grad():
        _, _, supervised = task._train_logits((clip, mask, info))
    assert supervised.tolist() == [[True, True, True], [False, False, True]]


def test_every_frame_supervision_needs_every_frames_mask():
    task = SegmentationTask(MODEL, LOSS, OPTIM, supervise="every")
    with pytest.raises(DataError, match="needs every frame's mask.*clip_masks"):
        task._train_logits((torch.rand(1, 3, 3, 5, 7), torch.ones(1, 1, 5, 7)))


def test_a_model_without_a_state_scores_each_frame_alone():
    from dflow.models import build_model

    torch.manual_seed(0)
    net = build_model("fastscnn")
    net.eval()
    clip = torch.rand(2, 3, 3, 64, 64)
    per_frame, state = net.forward_clip(clip)
    assert state is None and per_frame.shape == (2, 3, 1, 64, 64)
    for t in range(3):
        torch.testing.assert_close(per_frame[:, t], net(clip[:, t : t + 1]))


def test_progressive_resizing_shrinks_the_first_epochs_batches_by_block_means():
    task = SegmentationTask(MODEL, LOSS, OPTIM, supervise="every", low_res_epochs=1, low_res_factor=2)
    clip = torch.rand(2, 3, 3, 6, 8)
    masks = torch.zeros(2, 3, 1, 6, 8)
    masks[..., :3, :] = 1  # the top half: rows 0-2, so the block of rows 2-3 is half target
    masks[..., 3, :4] = 1  # ... made a 3-of-4 majority in its left half
    small, small_masks = task.shrink(clip, masks)
    expected = clip.reshape(2, 3, 3, 3, 2, 4, 2).mean(dim=(4, 6))  # numpy-style block means
    torch.testing.assert_close(small, expected)
    assert small_masks.shape == (2, 3, 1, 3, 4)
    assert small_masks[0, 0, 0].tolist() == [[1, 1, 1, 1], [1, 1, 0, 0], [0, 0, 0, 0]]
    task.log = lambda *a, **k: None  # no trainer to log to
    assert torch.isfinite(task.training_step((clip, masks), 0))  # a step trains at the small size
    task.low_res_epochs = 0  # from then on: the data's own size
    assert task.shrink(clip, masks)[0] is clip


def test_crop_mode_trains_on_random_windows_at_the_datas_own_resolution():
    """task.low_res_mode=crop: each clip of the batch gives one window, 1/factor of each side
    (rounded up), at a place drawn from the seeded generator; the same place in all its frames
    and masks, its pixels those of the full-size clip."""
    task = SegmentationTask(
        MODEL, LOSS, OPTIM, supervise="every", low_res_epochs=1, low_res_factor=2, low_res_mode="crop"
    )
    clip = torch.rand(3, 2, 3, 7, 10)
    masks = (torch.rand(3, 2, 1, 7, 10) > 0.5).float()
    torch.manual_seed(5)
    small, small_masks = task.shrink(clip, masks)
    assert small.shape == (3, 2, 3, 4, 5) and small_masks.shape == (3, 2, 1, 4, 5)
    for b in range(3):  # the oracle: the one place in the full clip where the window matches
        places = [
            (y, x) for y in range(4) for x in range(6) if torch.equal(clip[b, ..., y : y + 4, x : x + 5], small[b])
        ]
        assert len(places) == 1
        ((y, x),) = places
        assert torch.equal(small_masks[b], masks[b, ..., y : y + 4, x : x + 5])
    torch.manual_seed(5)
    assert torch.equal(task.shrink(clip, masks)[0], small)  # the seeded draw: a resumed step crops the same
    # under DDP, process r holds the clips r, r + 2, ... of the whole batch: each gets the window
    # one process with the whole batch gives it
    batch, batch_masks = torch.rand(4, 2, 3, 7, 10), torch.rand(4, 2, 1, 7, 10)
    torch.manual_seed(6)
    whole, whole_masks = random_windows(batch, batch_masks, 2)
    for rank in (0, 1):
        torch.manual_seed(6)
        share, share_masks = random_windows(batch[rank::2], batch_masks[rank::2], 2, rank=rank, world_size=2)
        assert torch.equal(share, whole[rank::2]) and torch.equal(share_masks, whole_masks[rank::2])
    with pytest.raises(ValueError, match="task.low_res_mode: .shrink. is not allowed; it must be one of resize, crop"):
        SegmentationTask(MODEL, LOSS, OPTIM, low_res_mode="shrink")


def eager_and_compiled(model: dict) -> tuple[SegmentationTask, SegmentationTask]:
    """Two tasks with the same weights, the second compiled (compile=true), neither logging."""
    torch.manual_seed(0)
    eager = SegmentationTask(model, LOSS, OPTIM, supervise="every")
    compiled = SegmentationTask(model, LOSS, OPTIM, supervise="every")
    compiled.load_state_dict(eager.state_dict())
    compiled.compile_net()
    for task in (eager, compiled):
        task.log = lambda *a, **k: None
    return eager, compiled


def test_a_compiled_task_trains_like_the_eager_one_and_keeps_its_parameter_names():
    """compile=true compiles what a training step calls and leaves the module as it is: the same
    loss to float rounding, checkpoint keys without a compile wrapper's prefix, eager evaluation."""
    from dflow.deploy.cpu import can_compile

    if not can_compile("cpu", quiet=True):
        pytest.skip("torch.compile needs a C++ compiler on the CPU")
    eager, compiled = eager_and_compiled(MODEL)
    clip, masks = torch.rand(2, 3, 3, 8, 8), (torch.rand(2, 3, 1, 8, 8) > 0.5).float()
    torch.testing.assert_close(compiled.training_step((clip, masks), 0), eager.training_step((clip, masks), 0))
    assert list(compiled.state_dict()) == list(eager.state_dict())
    assert compiled.net.forward.__func__ is type(compiled.net).forward  # the module itself is not wrapped


def test_a_compiled_task_trains_on_after_the_frame_size_changes():
    """Progressive resizing under compile=true: the step at full size after steps at the low size
    (a stride-4 stem's sizes broke inductor's dynamic-shape graph) gives the eager step's loss."""
    from dflow.deploy.cpu import can_compile

    if not can_compile("cpu", quiet=True):
        pytest.skip("torch.compile needs a C++ compiler on the CPU")
    model = {"name": "dflow", "colours": ["rgb", "y"], "hidden_channels": [4], "stem_stride": 4, "stem_channels": 4}
    eager, compiled = eager_and_compiled(model)
    for height, width in ((8, 12), (16, 24)):
        clip, masks = torch.rand(2, 3, 3, height, width), (torch.rand(2, 3, 1, height, width) > 0.5).float()
        torch.testing.assert_close(compiled.training_step((clip, masks), 0), eager.training_step((clip, masks), 0))


def test_a_low_res_epoch_validates_the_model_at_its_training_size():
    """task.low_res_val: a low-res epoch's validation (window batches and streamed sequences)
    runs the model on frames shrunk as training shrinks them and scales its logits back to the
    frame's size; test, and epochs past low_res_epochs, run at full size. Oracle: OpenCV's area
    shrink and bilinear resize."""
    from types import SimpleNamespace

    import cv2

    from dflow.evaluation.streaming import stream_masks

    torch.manual_seed(0)
    task = SegmentationTask(MODEL, LOSS, OPTIM, supervise="every", low_res_epochs=1, low_res_factor=2, low_res_val=True)
    task.eval()
    task.log = lambda *a, **k: None
    task._trainer = SimpleNamespace(state=SimpleNamespace(fn="fit"), current_epoch=0)
    frames = (np.random.default_rng(0).random((3, 12, 16, 3)) * 255).astype(np.uint8)
    clip = torch.from_numpy(frames).permute(0, 3, 1, 2)[None].float() / 255  # (1, T, 3, H, W)

    def small(frame: np.ndarray) -> torch.Tensor:
        shrunk = cv2.resize(frame.astype(np.float32) / 255, (8, 6), interpolation=cv2.INTER_AREA)
        return torch.from_numpy(shrunk).permute(2, 0, 1)[None]

    def grown(logits: torch.Tensor) -> np.ndarray:
        return cv2.resize(logits[0, 0].detach().numpy(), (16, 12), interpolation=cv2.INTER_LINEAR)

    with torch.no_grad():
        expected = grown(task.net(torch.stack([small(f) for f in frames], dim=1)))
        out = task._shared_step((clip, torch.zeros(1, 1, 12, 16)), "val")
        np.testing.assert_allclose(out["logits"][0, 0].numpy(), expected, atol=1e-5)
        assert task.eval_factor() == 2
        streamed = list(stream_masks(task.net, frames, 0.0, factor=task.eval_factor()))
        state = None
        for frame, mask in zip(frames, streamed, strict=True):
            logits, state = task.net.step(small(frame), state)
            assert mask.shape == (12, 16) and torch.equal(mask, torch.from_numpy(grown(logits) > 0))
    task._trainer.current_epoch = 1  # past the low-res epochs: full size
    assert task.eval_factor() == 1
    task._trainer = SimpleNamespace(state=SimpleNamespace(fn="test"), current_epoch=0)
    assert task.eval_factor() == 1  # test never shrinks
    with torch.no_grad():
        torch.testing.assert_close(task._shared_step((clip, torch.zeros(1, 1, 12, 16)), "test")["logits"], task(clip))


def test_val_and_test_run_a_channels_last_copy_with_the_forwards_logits():
    """On a CPU the window and streaming passes run a channels-last copy of the weights (the
    deployed layout): the same logits as the module's own forward and step, while the trained
    module keeps its layout and the copy follows its weights at the next pass."""
    from dflow.cells.base import has_channels_last_weights
    from dflow.evaluation.streaming import stream_masks

    torch.manual_seed(0)
    task = SegmentationTask({"name": "dflow", "colours": ["rgb", "y"], "hidden_channels": [4, 4]}, LOSS, OPTIM)
    clip = torch.rand(2, 4, 3, 12, 16)
    task._refresh_eval_net()
    copy = task.eval_net()
    assert copy is not task.net and has_channels_last_weights(copy) and not has_channels_last_weights(task.net)
    assert all(name.startswith("net.") for name in task.state_dict())  # the copy is in no checkpoint
    with torch.no_grad():
        torch.testing.assert_close(task._window_logits(clip), task(clip), atol=1e-5, rtol=1e-5)
    frames = (np.random.default_rng(1).random((5, 12, 16, 3)) * 255).astype(np.uint8)
    assert all(
        torch.equal(a, b) for a, b in zip(stream_masks(copy, frames), stream_masks(task.net, frames), strict=True)
    )
    with torch.no_grad():
        next(task.net.parameters()).add_(1.0)  # a training step changes the weights
    task._refresh_eval_net()
    with torch.no_grad():
        torch.testing.assert_close(task._window_logits(clip), task(clip), atol=1e-5, rtol=1e-5)
