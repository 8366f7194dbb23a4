"""The tf.data training pipeline: KITTI raw samples -> batches of docs/design.md.

A batch is a dict ``left``, ``right`` ``[B, F, H, W, 3]`` float32 in [0, 1] (frame 0 = t,
then the sources in ``cfg.src_offsets`` order), ``intrinsics_gt`` ``[B, 4]`` (fx, fy, x0, y0
in pixels of the working resolution) and ``baseline_m`` ``[B]``; with ``calibration_dates``
also ``calibration_index`` ``[B]`` int32 (``model.intrinsics_head=per_sequence``).

Decisions worth knowing:

* Resizing: OpenCV ``INTER_AREA`` when shrinking (a box filter, which is what monodepth's
  ``tf.image.resize_area`` does and avoids aliasing at 1242 -> 512), ``INTER_LINEAR`` when
  enlarging. Both use the half-pixel convention, so the GT intrinsics are mapped with
  ``x' = (x + 0.5) * s - 0.5`` (``RawCalibration.intrinsics_at``).
* Order and resume: the pipeline is a pure function of (dataset, cfg, seed). Sample
  positions ``k = 0, 1, 2, ...`` run through epochs; epoch ``e`` visits the samples in a
  permutation drawn from a stateless Philox generator keyed by ``(seed, e)``, and sample
  ``k``'s augmentation is keyed by ``(seed, k)``. Batch ``b`` holds positions
  ``b*B .. b*B+B-1`` (batches run across epoch ends), so ``skip_batches=n`` starts exactly
  where an uninterrupted run's batch ``n`` is — images, order and augmentation.
  Because only indices are shuffled, the permutation is exact (an infinite shuffle buffer);
  ``cfg.shuffle_buffer`` is therefore not needed and not used.
* Several workers (:class:`Shard`): worker ``w`` of ``N`` takes the ``w``-th of ``N`` equal,
  contiguous slices of every global batch's positions and loads only those samples, so the
  workers' shards are disjoint, an epoch's ``n`` positions are covered once across them, and
  the global batch ``b`` (the workers' slices in worker order) is the one-process batch ``b``
  sample for sample, augmentation included.
* Decoding: PNG/JPEG files are decoded with OpenCV (which releases the GIL) inside
  ``tf.numpy_function``, so unreadable files raise the same errors as
  :func:`st_monodepth.data.kitti.read_image`, naming the file. The uint8 -> float
  conversion and the colour augmentation are one per-channel 256-entry table lookup
  (``cv2.LUT``): a per-pixel ``tf.pow`` costs ~25 ms a sample at 256x512 and was the
  bottleneck of the cached path.
* Caching (``cfg.cache``): ``"memory"`` keeps every decoded, resized uint8 image after first
  use; a directory holds a one-time resized uint8 copy of every image
  (:func:`make_preprocessed_cache`), read back with plain TF file ops — no PNG decoding.
  Both cache before augmentation, so augmentation still differs every epoch.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import os
import threading
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import cv2
import numpy as np
import tensorflow as tf

from st_monodepth.config import DataConfig
from st_monodepth.data.kitti import RawDataset, read_image

log = logging.getLogger(__name__)

__all__ = ["make_dataset", "make_preprocessed_cache", "epoch_permutation", "resize_image",
           "augment_sample", "calibration_indices", "Shard", "WHOLE", "CACHE_FORMAT",
           "UNKNOWN_CALIBRATION"]

CACHE_FORMAT = 1
FLIP_PROB = 0.5          # monodepth's flip probability (independent of cfg.augment_prob)
_MAX_EPOCHS = 2 ** 62    # "forever" for the epoch counter
# calibration_index of a sample whose date is not in calibration_dates: the model gives it
# its default K (any index outside the list does).
UNKNOWN_CALIBRATION = -1


def resize_image(img: np.ndarray, width: int, height: int) -> np.ndarray:
    """Resize a uint8 ``[H, W, 3]`` image: area filter when shrinking, bilinear otherwise."""
    h0, w0 = img.shape[:2]
    if (w0, h0) == (width, height):
        return img
    interp = cv2.INTER_AREA if (width <= w0 and height <= h0) else cv2.INTER_LINEAR
    return cv2.resize(img, (width, height), interpolation=interp)


def _perm_seed(seed, epoch):
    # Negative second key component for permutations, non-negative k for augmentation, so
    # the two Philox streams never share a key.
    return tf.stack([tf.cast(seed, tf.int64), -1 - tf.cast(epoch, tf.int64)])


def _epoch_perm_tf(n: int, seed, epoch) -> tf.Tensor:
    keys = tf.random.stateless_uniform([n], seed=_perm_seed(seed, epoch), minval=None,
                                       maxval=None, dtype=tf.int64, alg="philox")
    return tf.cast(tf.argsort(keys, stable=True), tf.int64)


def epoch_permutation(num_samples: int, seed: int, epoch: int) -> np.ndarray:
    """The order (sample indices) in which training epoch ``epoch`` visits the dataset."""
    return _epoch_perm_tf(num_samples, seed, epoch).numpy()


# ------------------------------------------------------------------------------------------
# Augmentation
# ------------------------------------------------------------------------------------------
def _draws(seed):
    """The per-sample random numbers: [apply colour, gamma, brightness, colour r, g, b, flip]."""
    return tf.random.stateless_uniform([7], seed=seed, alg="philox")


def _lerp(t, r):
    return r[0] + (r[1] - r[0]) * t


def _colour_params(u, cfg: DataConfig):
    return _lerp(u[1], cfg.gamma_range), _lerp(u[2], cfg.brightness_range), _lerp(u[3:6], cfg.color_range)


def _do_colour(u, cfg: DataConfig):
    return cfg.augment_color and cfg.augment_prob > 0, u[0] < cfg.augment_prob


def _colour_lut(u, cfg: DataConfig) -> tf.Tensor:
    """``float32 [256, 3]``: the sample's colour transform of every uint8 value, per channel.

    The transform is pointwise per channel, so evaluating it on the 256 possible inputs and
    looking pixels up (OpenCV ``LUT``) gives exactly ``augment_sample``'s result at ~1/6 of
    the cost of a per-pixel ``pow`` — which otherwise dominates the cached path.
    """
    x = tf.range(256, dtype=tf.float32)[:, None] / 255.0
    plain = tf.tile(x, [1, 3])
    enabled, apply = _do_colour(u, cfg)
    if not enabled:
        return plain
    gamma, brightness, colour = _colour_params(u, cfg)
    return tf.cond(apply, lambda: tf.clip_by_value(tf.pow(x, gamma) * brightness * colour, 0.0, 1.0),
                   lambda: plain)


def _flip(u, cfg: DataConfig, left, right, intrinsics):
    if not cfg.augment_flip:
        return left, right, intrinsics
    width = tf.cast(tf.shape(left)[2], tf.float32)

    def flip():
        x0 = width - 1.0 - intrinsics[2]
        return (tf.reverse(right, axis=[2]), tf.reverse(left, axis=[2]),
                tf.stack([intrinsics[0], intrinsics[1], x0, intrinsics[3]]))
    return tf.cond(u[6] < FLIP_PROB, flip, lambda: (left, right, intrinsics))


def augment_sample(left, right, intrinsics, cfg: DataConfig, seed):
    """Augment one sample; ``left``/``right`` float32 ``[F, H, W, 3]`` in [0, 1].

    ``seed``: int64 ``[2]`` stateless seed (the pipeline uses ``(seed, position)``; this pure
    TF version gives the same result as the pipeline's table lookup, for in-memory data).
    Colour (probability ``cfg.augment_prob``): ``clip(img ** gamma * brightness * colour_c,
    0, 1)`` with one (gamma, brightness, colour) for every view and frame of the sample, as
    monodepth. Flip (probability 0.5 when ``cfg.augment_flip``): mirror and swap the cameras
    for every frame — the new left is the mirrored right camera at t *and* at every t', so
    temporal pairs still come from one physical camera and positive disparities stay
    positive (the flipped pair's D^l is the mirrored D^r) — and map ``x0 -> W - 1 - x0``
    (pixel centres at integer coordinates). With learned intrinsics a flipped batch asks for
    a mirrored principal point, so x0 becomes ambiguous; that is why flipping is off by
    default.
    """
    u = _draws(seed)
    enabled, apply = _do_colour(u, cfg)
    if enabled:
        gamma, brightness, colour = _colour_params(u, cfg)
        f = lambda x: tf.clip_by_value(tf.pow(x, gamma) * brightness * colour, 0.0, 1.0)
        left, right = tf.cond(apply, lambda: (f(left), f(right)), lambda: (left, right))
    return _flip(u, cfg, left, right, intrinsics)


def _apply_lut(imgs: np.ndarray, lut: np.ndarray) -> np.ndarray:
    """uint8 ``[N, H, W, 3]`` -> float32 through a per-channel ``[256, 3]`` table (GIL-free)."""
    n, h, w, _ = imgs.shape
    out = cv2.LUT(np.ascontiguousarray(imgs).reshape(n * h, w, 3), lut.reshape(1, 256, 3))
    return out.reshape(n, h, w, 3)


# ------------------------------------------------------------------------------------------
# Preprocessed cache
# ------------------------------------------------------------------------------------------
def _cache_dir(out_dir, cfg: DataConfig) -> Path:
    return Path(out_dir) / f"{cfg.height}x{cfg.width}"


def _cache_name(src: Path) -> str:
    h = hashlib.sha1(str(Path(src).resolve()).encode()).hexdigest()
    return f"{h[:2]}/{h}.rgb"


def make_preprocessed_cache(dataset: RawDataset, cfg: DataConfig, out_dir,
                            num_workers: int | None = None) -> dict[Path, Path]:
    """Write every image of ``dataset`` once, resized to ``cfg.height x cfg.width``, as raw
    uint8 RGB (``H*W*3`` bytes, no header) under ``out_dir/HxW/``; return source -> file.

    Incremental and safe to re-run: ``manifest.json`` records each source's size and
    mtime, so only new or changed images are (re-)encoded; files are named by a hash of
    the absolute source path (no index to allocate, so concurrent builders cannot clash)
    and written atomically. One directory can serve several splits and resolutions.
    """
    root = _cache_dir(out_dir, cfg)
    root.mkdir(parents=True, exist_ok=True)
    manifest_path = root / "manifest.json"
    manifest = {"format": CACHE_FORMAT, "height": cfg.height, "width": cfg.width,
                "resize": "area (shrink) / bilinear (enlarge), OpenCV", "images": {}}
    if manifest_path.exists():
        try:
            old = json.loads(manifest_path.read_text())
            if old.get("format") == CACHE_FORMAT:
                manifest["images"] = old.get("images", {})
        except (OSError, ValueError):
            log.warning("%s is unreadable; rebuilding the cache index", manifest_path)
    images = manifest["images"]

    out: dict[Path, Path] = {}
    todo = []
    for src in dataset.image_paths():
        st = src.stat()
        key = str(src.resolve())
        dst = root / _cache_name(src)
        out[src] = dst
        rec = images.get(key)
        if not (rec and rec[1] == st.st_size and rec[2] == st.st_mtime_ns and dst.exists()):
            todo.append((src, key, dst, st))
    if not todo:
        return out

    lock = threading.Lock()
    nbytes = cfg.height * cfg.width * 3

    def save_manifest():
        tmp = manifest_path.with_suffix(f".tmp{os.getpid()}")
        tmp.write_text(json.dumps(manifest))
        os.replace(tmp, manifest_path)

    def encode(item):
        src, key, dst, st = item
        img = resize_image(read_image(src), cfg.width, cfg.height)
        assert img.nbytes == nbytes
        dst.parent.mkdir(exist_ok=True)
        tmp = dst.with_suffix(f".tmp{os.getpid()}_{threading.get_ident()}")
        img.tofile(tmp)
        os.replace(tmp, dst)
        with lock:
            images[key] = [dst.relative_to(root).as_posix(), st.st_size, st.st_mtime_ns]

    workers = num_workers or (cfg.num_parallel_calls if cfg.num_parallel_calls > 0 else os.cpu_count())
    t0 = time.time()
    log.info("caching %d images at %dx%d in %s", len(todo), cfg.width, cfg.height, root)
    with ThreadPoolExecutor(max_workers=max(1, workers)) as pool:
        for i, _ in enumerate(pool.map(encode, todo), 1):
            if i % 2000 == 0:          # survive an interrupted build without redoing it all
                with lock:
                    save_manifest()
    save_manifest()
    log.info("cached %d images in %.1f s", len(todo), time.time() - t0)
    return out


# ------------------------------------------------------------------------------------------
# The dataset
# ------------------------------------------------------------------------------------------
class _Decoder:
    """Decodes images by id with OpenCV; optionally keeps them (``cfg.cache == 'memory'``)."""

    def __init__(self, paths: list[Path], width: int, height: int, keep: bool):
        self.paths, self.width, self.height, self.keep = paths, width, height, keep
        self.memory: dict[int, np.ndarray] = {}

    def one(self, i: int) -> np.ndarray:
        img = self.memory.get(i)
        if img is None:
            img = resize_image(read_image(self.paths[i]), self.width, self.height)
            if self.keep:
                self.memory[i] = img
        return img

    def __call__(self, ids: np.ndarray) -> np.ndarray:
        return np.stack([self.one(int(i)) for i in ids])


@dataclasses.dataclass(frozen=True)
class Shard:
    """One input pipeline's part of every global batch: slice ``index`` of ``count`` equal,
    contiguous slices, served as ``local_replicas`` consecutive per-replica batches (a worker
    with several devices feeds them in turn, which keeps the replicas in global order)."""
    count: int
    index: int
    local_replicas: int

    def replica_batch(self, batch_size: int) -> int:
        """The per-replica batch of a global ``batch_size``; refuses a batch that does not split."""
        if not (self.count >= 1 and 0 <= self.index < self.count and self.local_replicas >= 1):
            raise ValueError(f"{self} is not a shard (need count >= 1, 0 <= index < count, "
                             "local_replicas >= 1)")
        parts = self.count * self.local_replicas
        if batch_size % parts:
            raise ValueError(f"train.batch_size={batch_size} does not split into {self.count} "
                             f"worker(s) x {self.local_replicas} replica(s)")
        return batch_size // parts


WHOLE = Shard(1, 0, 1)   # one input pipeline for the whole global batch


def calibration_indices(dataset: RawDataset, calibration_dates: Sequence[str]) -> np.ndarray:
    """int32 ``[N]``: each sample's position in ``calibration_dates`` (its drive date, the
    first part of its split line; KITTI raw calibrates once per date), or
    :data:`UNKNOWN_CALIBRATION` for a date not listed."""
    index = {d: i for i, d in enumerate(calibration_dates)}
    return np.array([index.get(s.entry.date, UNKNOWN_CALIBRATION) for s in dataset.samples],
                    np.int32)


def make_dataset(dataset: RawDataset, cfg: DataConfig, batch_size: int, training: bool = True,
                 seed: int = 0, repeat: bool = True, skip_batches: int = 0,
                 validate: bool | None = None, return_index: bool = False,
                 shard: Shard = WHOLE,
                 calibration_dates: Sequence[str] = ()) -> tf.data.Dataset:
    """Batches of ``dataset`` in the design.md batch format (see the module docstring).

    ``training``: shuffle (per-epoch permutation) and augment; otherwise samples come in
    dataset order without augmentation. ``repeat``: endless stream; else one epoch (the
    last partial batch is dropped when training so shapes stay static, kept otherwise).
    ``skip_batches``: start at batch ``n`` of the uninterrupted stream (resume).
    ``validate``: run ``dataset.validate()`` first (default: when ``cfg.skip_unreadable``,
    so that bad samples are removed and counted before the order is fixed).
    ``return_index``: add ``index`` (sample index) and ``position`` (stream position) keys.
    ``shard``: this worker's slice of every global batch of ``batch_size``, in batches of
    ``shard.replica_batch(batch_size)`` (only with ``training`` or ``repeat``, where every
    global batch is whole).
    ``calibration_dates`` (``model.calibration_dates``; empty: no such key): add
    ``calibration_index`` (:func:`calibration_indices`).
    ``cfg.num_parallel_calls <= 0`` means AUTOTUNE.
    """
    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    if skip_batches < 0:
        raise ValueError(f"skip_batches must be >= 0, got {skip_batches}")
    if tuple(dataset.src_offsets) != tuple(cfg.src_offsets):
        raise ValueError(f"dataset was built with src_offsets {dataset.src_offsets} but "
                         f"cfg.src_offsets is {tuple(cfg.src_offsets)}")
    if validate is None:
        validate = cfg.skip_unreadable
    if validate:
        dataset.validate()
    n = len(dataset)
    if n == 0:
        raise ValueError(f"no usable samples in {dataset.root} (stats: {dataset.stats})")
    f, h, w = dataset.num_frames, cfg.height, cfg.width

    paths = dataset.image_paths()
    ids = {p: i for i, p in enumerate(paths)}
    left_ids = np.array([[ids[p] for p in s.left] for s in dataset.samples], np.int32)
    right_ids = np.array([[ids[p] for p in s.right] for s in dataset.samples], np.int32)
    image_ids = tf.constant(np.concatenate([left_ids, right_ids], axis=1))       # [N, 2F]
    intrinsics = tf.constant(np.stack([s.calib.intrinsics_at(w, h) for s in dataset.samples]))
    baselines = tf.constant(np.array([s.baseline_m for s in dataset.samples], np.float32))
    calib_index = (tf.constant(calibration_indices(dataset, calibration_dates))
                   if calibration_dates else None)

    if cfg.cache not in ("", "memory"):
        files = make_preprocessed_cache(dataset, cfg, cfg.cache)
        file_table = tf.constant([str(files[p]) for p in paths])

        def load(idx):
            def one(i):
                raw = tf.io.decode_raw(tf.io.read_file(file_table[i]), tf.uint8)
                return tf.reshape(raw, [h, w, 3])
            return tf.stack([one(image_ids[idx, j]) for j in range(2 * f)])
    else:
        decoder = _Decoder(paths, w, h, keep=cfg.cache == "memory")

        def load(idx):
            return tf.numpy_function(decoder, [image_ids[idx]], tf.uint8, stateful=False)

    seed_t = tf.constant(seed, tf.int64)

    def sample(position, idx):
        imgs = tf.ensure_shape(load(idx), [2 * f, h, w, 3])
        u = _draws(tf.stack([seed_t, position]))
        # uint8 -> [0, 1] float (and the colour augmentation) in one table lookup.
        lut = _colour_lut(u, cfg if training else dataclasses.replace(cfg, augment_color=False))
        imgs = tf.ensure_shape(tf.numpy_function(_apply_lut, [imgs, lut], tf.float32, stateful=False),
                               [2 * f, h, w, 3])
        left, right, k = imgs[:f], imgs[f:], intrinsics[idx]
        if training:
            left, right, k = _flip(u, cfg, left, right, k)
        out = {"left": left, "right": right, "intrinsics_gt": k, "baseline_m": baselines[idx]}
        if calib_index is not None:
            out["calibration_index"] = calib_index[idx]
        if return_index:
            out.update(index=idx, position=position)
        return out

    start = int(skip_batches) * batch_size
    if training:
        e0, offset = divmod(start, n)
        epochs = tf.data.Dataset.range(e0, _MAX_EPOCHS if repeat else 1)
        positions = epochs.flat_map(lambda e: tf.data.Dataset.from_tensor_slices(
            (e * n + tf.range(n, dtype=tf.int64), _epoch_perm_tf(n, seed_t, e)))).skip(offset)
    else:
        stream = tf.data.Dataset.range(start, _MAX_EPOCHS if repeat else n)
        positions = stream.map(lambda k: (k, k % n))

    out_batch = shard.replica_batch(batch_size)
    if shard != WHOLE:
        if not (training or repeat):
            raise ValueError("a sharded dataset needs whole global batches (training or repeat)")
        lo = shard.index * out_batch * shard.local_replicas
        hi = lo + out_batch * shard.local_replicas
        # Slice the positions before any sample is loaded: a worker reads only its own samples.
        positions = positions.batch(batch_size, drop_remainder=True).map(
            lambda k, i: (k[lo:hi], i[lo:hi])).unbatch()

    calls = cfg.num_parallel_calls if cfg.num_parallel_calls > 0 else tf.data.AUTOTUNE
    ds = positions.map(sample, num_parallel_calls=calls, deterministic=True)
    ds = ds.batch(out_batch, drop_remainder=training or repeat)
    ds = ds.prefetch(tf.data.AUTOTUNE)
    opts = tf.data.Options()
    opts.deterministic = True
    return ds.with_options(opts)
