"""Property-based fuzzing of every parser of user files (hypothesis).

Each target writes a generated file, parses it, and sorts the outcome: parsed, refused with a
documented error (an ``STError`` whose message names the file), or a *crash* (any other
exception, or a documented error that does not say which file). Crashes are collected rather
than raised so that one run counts them all; the first few are kept as examples.
Generators start from valid content and damage it (numbers replaced by words, NaN, huge
values, fields dropped or added, separators lost, binary junk), which reaches the parsers'
corners far sooner than uniform random text.
"""
from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import numpy as np

from hypothesis import HealthCheck, given, settings, strategies as st

NUMBER = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=32).map(repr),
                   st.integers(-10 ** 20, 10 ** 20).map(str),
                   st.sampled_from(["nan", "-inf", "1e999", "0x1f", "1,5", "--1", "", "é", "\x00"]))
JUNK = st.text(st.characters(codec="utf-8", exclude_categories=("Cs",)), max_size=12)
FIELD = st.one_of(NUMBER, NUMBER, NUMBER, JUNK)


def _line(fields) -> st.SearchStrategy[str]:
    return st.lists(fields, min_size=0, max_size=14).map(" ".join)


def _calib_line(keys) -> st.SearchStrategy[str]:
    return st.tuples(st.sampled_from(keys + ["", "calib_time", "X"]),
                     st.sampled_from([": ", ":", " ", ""]), _line(FIELD)).map("".join)


def _file(lines: st.SearchStrategy[str]) -> st.SearchStrategy[bytes]:
    text = st.lists(lines, max_size=8).map("\n".join).map(lambda s: s.encode("utf-8"))
    return st.one_of(text, text, text, st.binary(max_size=200))


CAM_KEYS = ["P_rect_02", "P_rect_03", "R_rect_00", "S_rect_02"]
VELO_KEYS = ["R", "T"]
SPLIT_LINE = st.tuples(st.sampled_from(["2011_09_26/2011_09_26_drive_0001_sync", "01", "a/b/c",
                                        "", "..", "x"]),
                       st.sampled_from([" ", "  ", "\t", ""]),
                       st.one_of(st.integers(-5, 10 ** 12).map(str), JUNK),
                       st.sampled_from([" l", " r", " x", "", " l extra"])).map("".join)
TIMESTAMP = st.one_of(
    st.datetimes().map(lambda d: d.strftime("%Y-%m-%d %H:%M:%S")).flatmap(
        lambda s: st.sampled_from([s, s + ".964389445", s + ".", s + ".12a", s + "." + "9" * 40])),
    JUNK)
YAML_VALUE = st.one_of(st.integers(), st.floats(), st.booleans(), st.none(), JUNK,
                       st.lists(st.integers(-3, 600), max_size=8),
                       st.dictionaries(JUNK, st.integers(), max_size=3))
SECTIONS = {"data": ["height", "width", "src_offsets", "gamma_range", "cache"],
            "model": ["arch", "encoder_widths", "num_blocks", "width_multiplier", "fc_units"],
            "loss": ["alpha", "num_scales", "min_depth_m"],
            "train": ["steps", "on_nonfinite", "lr_multipliers", "precision", "batch_size"]}


class Tally:
    """Cases, documented refusals and crashes of one target."""

    def __init__(self, name: str):
        self.name, self.cases, self.refused, self.crashes = name, 0, 0, []

    def run(self, fn, path: Path | None) -> None:
        from st_monodepth.errors import STError
        self.cases += 1
        try:
            fn()
        except STError as e:
            self.refused += 1
            if path is not None and path.name not in str(e):
                self.crashes.append(f"{type(e).__name__} without the file name: {e}"[:300])
        except Exception as e:   # noqa: BLE001 - counting these is the point
            self.crashes.append(f"{type(e).__name__}: {e}"[:300])

    def summary(self) -> dict:
        return {"target": self.name, "cases": self.cases, "refused": self.refused,
                "crashes": len(self.crashes), "examples": sorted(set(self.crashes))[:5]}


def _targets(tmp: Path):
    """(name, strategy, check(tally, example)) for every parser."""
    from st_monodepth.config import Config
    from st_monodepth.data import kitti
    from st_monodepth.evaluation import load_trajectory

    def write(name: str, blob: bytes) -> Path:
        p = tmp / name
        p.write_bytes(blob)
        return p

    def calibration(t, ex):
        cam, velo = ex
        d = tmp / "2011_09_26"
        d.mkdir(exist_ok=True)
        write("2011_09_26/" + kitti.CAM_TO_CAM, cam)
        write("2011_09_26/" + kitti.VELO_TO_CAM, velo)

        def parse():
            c = kitti.load_raw_calibration(d)
            c.intrinsics_at(128, 32), c.baseline_m
        t.run(parse, d)

    def split(t, blob):
        t.run(lambda: kitti.read_split(write("split.txt", blob)), tmp / "split.txt")

    def kitti_poses(t, blob):
        t.run(lambda: kitti.read_poses(write("poses.txt", blob)), tmp / "poses.txt")

    def trajectory(t, blob):
        t.run(lambda: load_trajectory(write("traj.txt", blob)), tmp / "traj.txt")

    def velodyne(t, blob):
        calib = kitti.RawCalibration(
            P_rect_02=np.array([[100.0, 0, 64, 0], [0, 100, 16, 0], [0, 0, 1, 0]]),
            P_rect_03=np.array([[100.0, 0, 64, -50], [0, 100, 16, 0], [0, 0, 1, 0]]),
            R_rect_00=np.eye(3), T_velo_to_cam=np.eye(4), image_size=(128, 32))
        path = write("scan.bin", blob)
        t.run(lambda: kitti.velodyne_to_depth(calib, kitti.read_velodyne(path)), path)

    def timestamps(t, blob):
        t.run(lambda: kitti.read_timestamps(write("timestamps.txt", blob)), tmp / "timestamps.txt")

    def odometry_times(t, blob):
        seq = tmp / "odom" / "sequences" / "00"
        seq.mkdir(parents=True, exist_ok=True)
        (seq / "times.txt").write_bytes(blob)
        t.run(lambda: kitti.OdometrySequence(tmp / "odom", 0).times, seq / "times.txt")

    def config_yaml(t, blob):
        t.run(lambda: Config.load(write("cfg.yaml", blob)), tmp / "cfg.yaml")

    def override(t, assignment):
        t.run(lambda: Config().override([assignment]), None)

    pose12 = _line(FIELD).map(lambda s: s)
    tum = st.lists(FIELD, min_size=0, max_size=9).map(" ".join)
    yaml_doc = st.dictionaries(st.sampled_from(list(SECTIONS) + ["extra"]),
                               st.one_of(st.dictionaries(
                                   st.sampled_from(sum(SECTIONS.values(), []) + ["nokey"]),
                                   YAML_VALUE, max_size=4), YAML_VALUE), max_size=4)
    import yaml
    yaml_blob = st.one_of(yaml_doc.map(lambda d: yaml.safe_dump(d).encode()),
                          _file(_line(JUNK)))
    assignment = st.tuples(st.sampled_from(list(SECTIONS) + ["x", ""]),
                           st.sampled_from([".", "", ".."]),
                           st.sampled_from(sum(SECTIONS.values(), []) + ["", "zz"]),
                           st.sampled_from(["=", "", "=="]),
                           st.one_of(NUMBER, JUNK, st.sampled_from(["[1, 2", "{a: 1}", "[]",
                                                                    "!!python/name:os.system",
                                                                    "stop", "skip"]))
                           ).map("".join)
    return [
        ("calibration files", st.tuples(_file(_calib_line(CAM_KEYS)), _file(_calib_line(VELO_KEYS))),
         calibration),
        ("split-list lines", _file(SPLIT_LINE), split),
        ("KITTI pose files", _file(pose12), kitti_poses),
        ("TUM / KITTI trajectory files", _file(tum), trajectory),
        ("Velodyne .bin", st.one_of(st.binary(max_size=96),
                                    st.lists(st.floats(width=32), max_size=24).map(
                                        lambda v: np.asarray(v, "<f4").tobytes())), velodyne),
        ("timestamps", _file(TIMESTAMP), timestamps),
        ("odometry times.txt", _file(_line(NUMBER)), odometry_times),
        ("config YAML", yaml_blob, config_yaml),
        ("--set overrides", assignment, override),
    ]


TARGETS = 9   # len(_targets(...)): the parsers fuzzed


def check_fuzz(cases_per_target: int) -> dict:
    """Fuzz every target with ``cases_per_target`` generated inputs."""
    tmp = Path(tempfile.mkdtemp(prefix="st_fuzz_"))
    results = []
    try:
        targets = _targets(tmp)
        assert len(targets) == TARGETS, len(targets)
        for name, strategy, check in targets:
            tally = Tally(name)
            run = settings(max_examples=cases_per_target, database=None, deadline=None,
                           derandomize=True, suppress_health_check=list(HealthCheck))(
                given(strategy)(lambda ex: check(tally, ex)))
            run()
            results.append(tally.summary())
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return {"cases": sum(r["cases"] for r in results),
            "crashes": sum(r["crashes"] for r in results), "targets": results}
