# The shared part of code_yaw_decoding.py and initial_code_size.py: random (t, t-1) pairs of a
# synthetic camera's training split, and the FC groups' input (both frames' codes) for them.
import numpy as np
import tensorflow as tf
from pathlib import Path

from st_monodepth.data import kitti


def random_training_pairs(root: Path, n: int) -> list:
    """``n`` samples of ``root``'s training split, drawn without replacement (seed 0)."""
    dataset = kitti.RawDataset(root / "raw", kitti.read_split(root / "splits" / "train_files.txt"),
                               src_offsets=(-1,))
    rng = np.random.default_rng(0)
    return [dataset.samples[i] for i in rng.choice(len(dataset.samples), n, replace=False)]


def fc_input(model, samples, height: int, width: int) -> tf.Tensor:
    """``[len(samples), D]``: what the FC groups read for each pair (t, t-1), at the model's
    input size."""
    load = lambda p: tf.image.resize(kitti.read_image(p)[None].astype(np.float32) / 255.,
                                     (height, width))
    frames = [tf.concat([load(s.left[j]) for s in samples], 0) for j in (0, 1)]
    return model.pair_features(
        [model._frame_code(model.encoder.encode(x, with_masks=False)[0]) for x in frames])
