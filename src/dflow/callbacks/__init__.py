"""The callbacks dflow adds to Lightning's, one per file; the configs name them by their full path
(`dflow.callbacks.quality.SegmentationQuality`), and the short names below keep older configs working."""

from dflow.callbacks.chosen_clips import ChosenClips
from dflow.callbacks.history import EpochHistory
from dflow.callbacks.learning_rate import LearningRate
from dflow.callbacks.prediction_images import PredictionImages
from dflow.callbacks.profiler import InferenceProfiler
from dflow.callbacks.progress import progress_bar
from dflow.callbacks.quality import SegmentationQuality
from dflow.callbacks.streaming import StreamingQuality

__all__ = [
    "ChosenClips",
    "EpochHistory",
    "InferenceProfiler",
    "LearningRate",
    "PredictionImages",
    "SegmentationQuality",
    "StreamingQuality",
    "progress_bar",
]
