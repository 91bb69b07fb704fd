"""Keyframes of a synthetic room with their true poses, for the pose-graph tests."""

import pytest
import torch

from aceslam.config import FeatureConfig
from aceslam.features.extractors import build_extractor
from aceslam.io.synthetic import SyntheticSequence, preset


@pytest.fixture(scope="module")
def keyframes_and_truth():
    seq = SyntheticSequence(preset("demo", num_frames=64, width=320, height=240, fx=262.5, fy=262.5, seed=3))
    extractor = build_extractor(FeatureConfig(scale=1.0), torch.device("cpu"))
    gt = seq.ground_truth
    picks = range(0, 64, 4)
    feats = [extractor.extract(seq.frame(i), seq.intrinsics) for i in picks]
    truth = [gt.world_from_cam_F44[i] for i in picks]
    return feats, truth
