"""Multi-worker training: TF_CONFIG validation, the port and assembly checks, who writes what,
and (slow) two real worker processes on this machine against a one-process run."""
from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import tensorflow as tf

from st_monodepth import cluster, training
from test_training import TINY

REPO = Path(__file__).resolve().parents[1]


def tf_config(ports, task_type="chief", index=0) -> str:
    return json.dumps({"cluster": {"chief": [f"127.0.0.1:{ports[0]}"],
                                   "worker": [f"127.0.0.1:{p}" for p in ports[1:]]},
                       "task": {"type": task_type, "index": index}})


def free_ports(n: int) -> list[int]:
    """Ports the kernel hands out now (released again, so TensorFlow can bind them)."""
    with contextlib.ExitStack() as stack:
        socks = [stack.enter_context(socket.socket()) for _ in range(n)]
        for s in socks:
            s.bind(("127.0.0.1", 0))
        return [s.getsockname()[1] for s in socks]


# ------------------------------------------------------------------------------------------
# TF_CONFIG, ports, roles (cheap)
# ------------------------------------------------------------------------------------------
def test_tf_config_gives_the_task_and_tensorflows_worker_ids():
    chief = cluster.parse_tf_config(tf_config([1001, 1002, 1003]))
    worker = cluster.parse_tf_config(tf_config([1001, 1002, 1003], "worker", 1))
    assert (chief.worker_id, chief.num_workers, chief.address) == (0, 3, "127.0.0.1:1001")
    assert (worker.worker_id, worker.address) == (2, "127.0.0.1:1003")
    no_chief = cluster.parse_tf_config(json.dumps(
        {"cluster": {"worker": ["a:1", "b:2"]}, "task": {"type": "worker", "index": 0}}))
    assert no_chief.worker_id == 0        # worker 0 is the chief without a chief job


@pytest.mark.parametrize("text, message", [
    (None, "needs the TF_CONFIG environment variable"),
    ("", "needs the TF_CONFIG environment variable"),
    ('{"cluster": {"chief": ["h:1"]}, "task": {"type": "chief", "index": 0}',
     "not valid JSON: Expecting ',' delimiter at line 1 column 70"),
    ('["h:1"]', 'no "cluster" object'),
    ('{"cluster": {"chief": ["h:1"]}}', 'no "task" object'),
    ('{"cluster": {"ps": ["h:1"]}, "task": {"type": "ps", "index": 0}}', "job 'ps' is not supported"),
    ('{"cluster": {"worker": []}, "task": {"type": "worker", "index": 0}}',
     "cluster.worker must be a non-empty list"),
    ('{"cluster": {"worker": ["h1"]}, "task": {"type": "worker", "index": 0}}',
     r"cluster.worker\[0\] is 'h1', not HOST:PORT"),
    ('{"cluster": {"worker": ["h:99999"]}, "task": {"type": "worker", "index": 0}}',
     r"cluster.worker\[0\] is 'h:99999'"),
    ('{"cluster": {"chief": ["a:1", "b:1"]}, "task": {"type": "chief", "index": 0}}', "one chief"),
    ('{"cluster": {"chief": ["a:1"], "worker": ["a:1"]}, "task": {"type": "chief", "index": 0}}',
     "lists a:1 more than once"),
    ('{"cluster": {"chief": ["a:1"]}, "task": {"type": "worker", "index": 0}}',
     "task.type is 'worker'; the cluster has the jobs"),
    ('{"cluster": {"chief": ["a:1"], "worker": ["b:1"]}, "task": {"type": "worker", "index": 1}}',
     "task.index is 1; cluster.worker has 1 address"),
    ('{"cluster": {"chief": ["a:1"]}, "task": {"type": "chief", "index": "0"}}', "task.index is '0'"),
])
def test_bad_tf_config_is_refused_naming_the_problem(text, message):
    with pytest.raises(cluster.ClusterConfigError, match=message):
        cluster.parse_tf_config(text)


def test_multiworker_strategy_reads_tf_config_first(monkeypatch):
    monkeypatch.setenv("TF_CONFIG", "{not json")
    with pytest.raises(cluster.ClusterConfigError, match="TF_CONFIG is not valid JSON"):
        training.make_strategy("multiworker", 60.0)
    monkeypatch.setenv("TF_CONFIG", tf_config(free_ports(2)))
    with pytest.raises(cluster.ClusterConfigError, match="cluster_timeout_s must be > 0"):
        training.make_strategy("multiworker", 0.0)


def test_port_in_use_is_named_before_tensorflow_binds_it():
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        task = cluster.parse_tf_config(tf_config([free_ports(1)[0], port], "worker", 0))
        with pytest.raises(cluster.ClusterConfigError,
                           match=f"port {port} of this task \\(worker 0 at 127.0.0.1:{port}"):
            cluster.check_port_free(task)
    cluster.check_port_free(task)          # released: usable again


def test_assembly_timeout_names_the_tasks_that_do_not_answer():
    with socket.socket() as peer:
        peer.bind(("127.0.0.1", 0))
        peer.listen()
        up, silent, me = peer.getsockname()[1], *free_ports(2)
        task = cluster.parse_tf_config(json.dumps({
            "cluster": {"chief": [f"127.0.0.1:{me}"],
                        "worker": [f"127.0.0.1:{up}", f"127.0.0.1:{silent}"]},
            "task": {"type": "chief", "index": 0}}))
        msg = cluster.assembly_timeout_message(task, 7.0)
        assert "train.cluster_timeout_s=7 s" in msg and "waited for 2 other task(s)" in msg
        assert f"no answer from worker 1 at 127.0.0.1:{silent} (not started" in msg
        assert str(up) not in msg.split("no answer from")[1]


def test_watchdog_names_the_silent_task_and_kills_the_waiting_process():
    """The watchdog process of join_cluster, on a stand-in for a task stuck in TensorFlow."""
    ports = free_ports(2)
    env = {**os.environ, "TF_CONFIG": tf_config(ports, "chief", 0)}
    watch = [sys.executable, "-m", "st_monodepth.cluster", "--watch"]
    with subprocess.Popen(["sleep", "60"]) as stuck:
        try:
            # stdin stays open: the waiting process has not joined (it ends in 0.5 s + probes)
            with subprocess.Popen(watch + [str(stuck.pid), "0.5"], env=env, cwd=REPO, text=True,
                                  stdin=subprocess.PIPE, stderr=subprocess.PIPE) as w:
                stderr = w.stderr.read()
            assert stuck.wait(timeout=10) == -signal.SIGKILL
        finally:
            stuck.kill()
    assert w.returncode == 1
    assert stderr == (f"error: the cluster did not assemble within train.cluster_timeout_s=0.5 s "
                        f"(chief 0 at 127.0.0.1:{ports[0]} waited for 1 other task(s)): no answer "
                        f"from worker 0 at 127.0.0.1:{ports[1]} (not started, crashed, or a wrong "
                        "address in TF_CONFIG)\n")
    with subprocess.Popen(["sleep", "60"]) as fine:
        try:
            r = subprocess.run(watch + [str(fine.pid), "30"], env=env, input="", timeout=60,
                               cwd=REPO)                 # end of input: the cluster is up
            assert r.returncode == 0 and fine.poll() is None
        finally:
            fine.kill()


def test_a_lost_peer_is_one_line_that_says_how_to_go_on():
    message = ("{{function_node __wrapped__CollectiveReduceV2_device_/job:chief/replica:0/task:0}} "
               "Collective ops is aborted by: Error reported from /job:worker/task:0: The "
               "following tasks are unhealthy (stopped sending heartbeats):\n"
               "/job:worker/replica:0/task:0\nThe tasks have crashed. [Op:CollectiveReduceV2]")
    e = cluster.lost_cluster_error(cluster.Role(0, 2), 6, message, "RUN/checkpoints/ckpt-4")
    assert str(e) == ("worker 0 lost the cluster during step 6: another task stopped (Collective "
                      "ops is aborted by: Error reported from /job:worker/task:0: The following "
                      "tasks are unhealthy (stopped sending heartbeats): "
                      "/job:worker/replica:0/task:0). Restart every task with --resume to "
                      "continue from the last checkpoint, RUN/checkpoints/ckpt-4")


def test_only_the_chief_writes_the_run_folder(tmp_path):
    chief, worker = cluster.Role(0, 2), cluster.Role(1, 2)
    assert cluster.role_of(tf.distribute.get_strategy()) == cluster.Role(0, 1)
    assert cluster.checkpoint_dir(tmp_path, chief) == tmp_path / "checkpoints"
    scratch = cluster.checkpoint_dir(tmp_path, worker)
    assert scratch == tmp_path / ".worker-1-scratch" / "checkpoints"
    assert (tmp_path / "checkpoints") not in scratch.parents
    with pytest.raises(ValueError, match="no scratch folder"):
        cluster.scratch_dir(tmp_path, chief)


# ------------------------------------------------------------------------------------------
# Two real workers (slow: four trainer processes)
# ------------------------------------------------------------------------------------------
STEPS, CHECKPOINT_EVERY = 16, 4
TASK_TIMEOUT_S = 240          # any one trainer process; they stop by themselves long before
CLUSTER_TIMEOUT_S = 60


def train_args(root: Path, run: Path, *extra: str) -> list[str]:
    sets = TINY + ["train.batch_size=4", f"train.checkpoint_every={CHECKPOINT_EVERY}",
                   "train.keep_checkpoints=5", f"train.cluster_timeout_s={CLUSTER_TIMEOUT_S}",
                   "train.image_every=8"]
    return [sys.executable, str(REPO / "tools" / "train.py"), "--config", "cpu",
            *[a for s in sets for a in ("--set", s)], "--data", str(root / "raw"),
            "--split", str(root / "splits" / "train_files.txt"), "--out", str(run),
            "--steps", str(STEPS), "--no-progress", *extra]


class Tasks:
    """Trainer processes that are always killed (SIGKILL: a TF task that waits on its peers
    ignores SIGTERM) when the test leaves, however it leaves."""

    def __init__(self, log_dir: Path):
        self.log_dir, self.procs = log_dir, []

    def start(self, name: str, args: list[str], tf_config_text: str | None, cpu: int | None):
        env = {**os.environ, "TF_CPP_MIN_LOG_LEVEL": "2"}
        env.pop("TF_CONFIG", None)
        if tf_config_text is not None:
            env["TF_CONFIG"] = tf_config_text
        cpus = sorted(os.sched_getaffinity(0))
        pin = (lambda: os.sched_setaffinity(0, {cpus[cpu % len(cpus)]})) if cpu is not None else None
        log = open(self.log_dir / f"{name}.log", "a")
        p = subprocess.Popen(args, env=env, stdout=log, stderr=subprocess.STDOUT, preexec_fn=pin)
        p.name, p.log = name, log
        self.procs.append(p)
        return p

    def cluster(self, tag: str, args: list[str]):
        """A chief and a worker on this machine, one CPU each, on ports free now."""
        ports = free_ports(2)
        return (self.start(f"{tag}-chief", args, tf_config(ports, "chief", 0), 0),
                self.start(f"{tag}-worker", args, tf_config(ports, "worker", 0), 1))

    def wait(self, p, timeout: float = TASK_TIMEOUT_S) -> int:
        try:
            return p.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
            pytest.fail(f"{p.name} did not stop within {timeout} s:\n{self.output(p)}")

    def output(self, p) -> str:
        p.log.flush()
        return (self.log_dir / f"{p.name}.log").read_text()[-4000:]

    def close(self):
        for p in self.procs:
            if p.poll() is None:
                p.kill()
                p.wait()
            p.log.close()


@pytest.fixture
def tasks(tmp_path):
    t = Tasks(tmp_path)
    yield t
    t.close()


def _finished_run(tmp_path_factory, root: Path, name: str, strategy: str) -> tuple[Path, float]:
    """A whole run through tools/train.py; returns its folder and wall time."""
    run = tmp_path_factory.mktemp(name) / "run"
    t = Tasks(run.parent)
    try:
        args = train_args(root, run, "--strategy", strategy)
        t0 = time.perf_counter()
        procs = t.cluster(name, args) if strategy == "multiworker" else [
            t.start(name, args, None, None)]
        for p in procs:
            assert t.wait(p) == 0, t.output(p)
        return run, time.perf_counter() - t0
    finally:
        t.close()


@pytest.fixture(scope="module")
def one_process_run(synthetic_root, tmp_path_factory) -> Path:
    """The reference: the same global batch and seed in one process, on one device."""
    return _finished_run(tmp_path_factory, synthetic_root, "one_process", "default")[0]


@pytest.fixture(scope="module")
def two_worker_run(synthetic_root, tmp_path_factory) -> tuple[Path, float]:
    return _finished_run(tmp_path_factory, synthetic_root, "two_workers", "multiworker")


def checkpoint_tensors(run: Path, step: int) -> dict[str, np.ndarray]:
    """Every float tensor of ``RUN/checkpoints/ckpt-STEP``: weights, Adam's moments, the
    intrinsics mean."""
    reader = tf.train.load_checkpoint(str(run / "checkpoints" / f"ckpt-{step}"))
    tensors = {k: reader.get_tensor(k) for k in reader.get_variable_to_shape_map()}
    return {k: v for k, v in tensors.items() if isinstance(v, np.ndarray) and v.dtype.kind == "f"}


def differences(run: Path, reference: Path, steps: int) -> tuple[float, float]:
    """(largest relative loss difference over steps 1..steps, largest difference of any
    checkpointed tensor at ``steps``, relative to the tensor's largest magnitude where that is
    above 1, as for the intrinsics mean of ~100 px); both runs log every step exactly once."""
    got, want = (training.read_jsonl(r / "metrics.jsonl") for r in (run, reference))
    assert [r["step"] for r in got] == [r["step"] for r in want] == list(range(1, STEPS + 1))
    a, b = (np.array([r["loss"] for r in x[:steps]]) for x in (got, want))
    ta, tb = checkpoint_tensors(run, steps), checkpoint_tensors(reference, steps)
    assert sorted(ta) == sorted(tb) and len(ta) > 50
    return (float(np.max(np.abs(a - b) / np.abs(b))),
            max(float(np.max(np.abs(ta[k] - tb[k])) / max(1.0, np.max(np.abs(tb[k])))) for k in ta))


def run_files(run: Path) -> set[str]:
    return {str(p.relative_to(run)) for p in run.rglob("*") if p.is_file()}


@pytest.mark.slow
def test_two_workers_train_like_one_process(one_process_run, two_worker_run):
    run, wall = two_worker_run
    # Both sum the same per-sample losses and gradients, in another order (two half-batch
    # means all-reduced against one mean), so they agree to float round-off: measured 1.6e-7
    # (loss) and 4e-7 (tensors) over the first 8 steps. From then on Adam, whose early update
    # is about lr * sign(g), turns round-off in near-zero gradients into whole steps of lr
    # (1e-3) and the runs drift apart: measured 6.9e-5 and 6.8e-4 after 16 steps.
    loss8, tensors8 = differences(run, one_process_run, 8)
    loss16, tensors16 = differences(run, one_process_run, STEPS)
    print(f"two workers, {STEPS} steps, {wall:.1f} s (both processes); against one process: "
          f"loss {loss8:.1e} / tensors {tensors8:.1e} after 8 steps, "
          f"{loss16:.1e} / {tensors16:.1e} after {STEPS}")
    assert loss8 < 1e-6 and tensors8 < 1e-5
    assert loss16 < 1e-3 and tensors16 < 1e-2


@pytest.mark.slow
def test_only_the_chief_writes_the_run_folder(two_worker_run):
    """The worker ran in the same folder: no scratch is left, one event file, one log line a
    step (checked in ``differences``: a worker appending would repeat steps), and the
    checkpoints the chief's manager keeps."""
    run, _ = two_worker_run
    files = run_files(run)
    ckpts = {f"checkpoints/ckpt-{s}.{ext}" for s in range(CHECKPOINT_EVERY, STEPS + 1, CHECKPOINT_EVERY)
             for ext in ("index", "data-00000-of-00001")}
    events = [f for f in files if f.startswith("tensorboard/")]
    assert len(events) == 1
    assert files == ckpts | {"checkpoints/checkpoint", "config.yaml", "data_info.json",
                             "metrics.jsonl", "observability.json", events[0]}
    assert training.read_jsonl(run / "metrics.jsonl")[-1]["step"] == STEPS


@pytest.mark.slow
def test_killed_worker_resumes_from_the_last_checkpoint_without_repeating_a_step(
        synthetic_root, two_worker_run, tasks, tmp_path):
    run = tmp_path / "run"
    args = train_args(synthetic_root, run, "--strategy", "multiworker")
    chief, worker = tasks.cluster("first", args)
    deadline = time.monotonic() + TASK_TIMEOUT_S
    while not any(r["step"] > CHECKPOINT_EVERY for r in training.read_jsonl(run / "metrics.jsonl")):
        assert chief.poll() is None and time.monotonic() < deadline, tasks.output(chief)
        time.sleep(0.02)
    worker.kill()
    worker.wait()
    killed_after = max(r["step"] for r in training.read_jsonl(run / "metrics.jsonl"))
    t0 = time.perf_counter()
    assert tasks.wait(chief, timeout=120) != 0           # it notices and stops by itself
    noticed_s = time.perf_counter() - t0
    assert "error: worker 0 lost the cluster during step" in tasks.output(chief), tasks.output(chief)
    last = int(tf.train.latest_checkpoint(str(run / "checkpoints")).rsplit("-", 1)[1])
    assert CHECKPOINT_EVERY <= last <= killed_after < STEPS
    print(f"worker killed after step {killed_after}; the chief stopped {noticed_s:.1f} s later; "
          f"last checkpoint: step {last}")

    for p in tasks.cluster("resumed", args + ["--resume"]):
        assert tasks.wait(p) == 0, tasks.output(p)
    # The resumed run is the uninterrupted one: the same batches from the restored state.
    loss, tensors = differences(run, two_worker_run[0], STEPS)
    print(f"resumed against uninterrupted: loss {loss:.1e}, tensors {tensors:.1e}")
    assert loss < 1e-6 and tensors < 1e-5
    assert not [f for f in run_files(run) if "worker" in f]


@pytest.mark.slow
def test_worker_that_never_comes_up_stops_the_chief_with_its_address(synthetic_root, tasks, tmp_path):
    ports = free_ports(2)
    args = train_args(synthetic_root, tmp_path / "run", "--strategy", "multiworker",
                      "--set", "train.cluster_timeout_s=5")
    chief = tasks.start("alone", args, tf_config(ports, "chief", 0), 0)
    assert tasks.wait(chief, timeout=120) == -signal.SIGKILL, tasks.output(chief)
    assert (f"error: the cluster did not assemble within train.cluster_timeout_s=5 s (chief 0 at "
            f"127.0.0.1:{ports[0]} waited for 1 other task(s)): no answer from worker 0 at "
            f"127.0.0.1:{ports[1]}") in tasks.output(chief)
